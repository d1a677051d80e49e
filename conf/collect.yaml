# `python -m collect`: the cell, the primitives, the policy and the run options.
defaults:
  - cell: sim
  - garment: null           # garment=<family>: conf/garment/<family>.yaml (docs/garments.md)
  - garment/material: null  # garment/material=<preset>: conf/garment/material/<preset>.yaml
  - primitives: paper
  - policy: rand
  - _self_

seed: 0
