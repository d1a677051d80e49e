# @package cell.garment
# garment=dress: sleeveless A-line dress: a strapped top flaring in straight sides to a wide hem.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: dress
