# @package cell.garment
# garment=shorts: shorts: a waistband, two short legs splaying 15 degrees, the crotch notch.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: shorts
