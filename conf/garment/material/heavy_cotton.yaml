# @package cell.garment
# garment/material=heavy_cotton: a heavyweight cotton tee: 1.6x the calibrated cloth's mass per
# area and 1.4x its thickness (2.7x stiffer in bending). Ratios, not fabric measurements.
areal_density: 1.29
young: 2.0e5
thickness: 0.7e-3
damping: 1.0e-4
friction: 0.5
