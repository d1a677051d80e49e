# @package cell.garment
# garment/material=terry: towel terry: 2.5x the calibrated cloth's mass per area, twice its thickness
# (8x stiffer in bending), twice its damping, and the loops' grip on itself. Ratios, not measurements.
areal_density: 2.0
young: 2.0e5
thickness: 1.0e-3
damping: 2.0e-4
friction: 0.8
