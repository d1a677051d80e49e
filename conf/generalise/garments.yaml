# The garment sets of `python -m evaluate generalise` (docs/generalise.md): set -> garment -> its
# overrides (the garment=<family> group, cell.garment.*, cell.physics.mat_color). Sets must be
# disjoint: no garment of one set shares its shape (family and sizes) or its look (garment and
# mat colour) with a garment of another.
#
# `seen` is what foldcell's models are trained on: the collection's default, the calibrated blue
# shirt on the pink mat. `unseen` differs from it in shape and in look at once.
seen:
  tshirt: []
unseen:
  tshirt_small_green: [cell.garment.chest_width=0.26, cell.garment.body_length=0.33, cell.garment.sleeve_length=0.1, cell.garment.color=green]
  longsleeve_red: [garment=longsleeve, cell.garment.color=red]
  tank_navy_grey: [garment=tank, cell.garment.color=navy, "cell.physics.mat_color=[0.72,0.72,0.7]"]
  towel_green: [garment=towel, cell.garment.color=green]
  shorts_blue_grey: [garment=shorts, "cell.physics.mat_color=[0.72,0.72,0.7]"]
