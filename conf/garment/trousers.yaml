# @package cell.garment
# garment=trousers: trousers: a waistband, two long legs nearly parallel (4 degrees), the crotch notch.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: trousers
