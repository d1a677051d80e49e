# `python -m collect`: the cell, the primitives and the run options.
defaults:
  - cell: sim
  - primitives: paper
  - _self_

seed: 0
