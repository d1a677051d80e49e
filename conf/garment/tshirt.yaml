# @package cell.garment
# garment=tshirt: short-sleeve crew-neck T-shirt (the calibrated default).
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: tshirt
