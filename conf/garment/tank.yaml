# @package cell.garment
# garment=tank: tank top: no sleeves, narrow straps, deep armholes, a scoop neck.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: tank
