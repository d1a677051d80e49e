# The paper's primitive heights and speeds (collect/cell/config.py PrimitiveConfig holds the defaults),
# e.g. `primitives.crumple_drops=3`.
defaults:
  - paper_base
  - _self_
