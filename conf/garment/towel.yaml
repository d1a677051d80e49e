# @package cell.garment
# garment=towel: towel: a rectangle.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: towel
