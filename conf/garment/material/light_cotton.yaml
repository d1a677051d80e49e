# @package cell.garment
# garment/material=light_cotton: the calibrated shirt's cloth (a light cotton jersey) with its mass
# per area (0.1 kg over the default shirt's 0.1243 m^2), so a larger garment weighs more.
# Presets are ratios to the calibrated cloth, not measurements of fabric; only the default shirt's
# cloth was calibrated (docs/garments.md, "Materials").
areal_density: 0.805
young: 2.0e5
thickness: 0.5e-3
damping: 1.0e-4
friction: 0.5
