# @package cell.garment
# garment=longsleeve: long-sleeve crew-neck top, the sleeves sloping at 45 degrees and narrowing to the cuff.
# The family's default size; docs/garments.md gives its range (e.g. cell.garment.chest_width=0.4).
family: longsleeve
