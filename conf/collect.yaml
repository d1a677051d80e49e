# `python -m collect`: the cell, the primitives, the policy and the run options.
defaults:
  - cell: sim
  - primitives: paper
  - policy: rand
  - _self_

seed: 0
