# @package cell.garment
# garment/material=knit: a loose knit: half the calibrated cloth's membrane stiffness (it stretches
# twice as far under one pull), 1.2x its mass per area, a little grippier. Ratios, not measurements.
areal_density: 0.97
young: 1.0e5
thickness: 0.5e-3
damping: 1.0e-4
friction: 0.6
