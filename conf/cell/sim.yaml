# The simulated cell (MuJoCo flex T-shirt), calibrated against the paper's baseline rows
# (`python -m evaluate calibrate`; README "How the simulation is built"). Every field and its
# default is defined once, in collect/cell/config.py (SimCellConfig), registered as `cell/sim_base`;
# override any of them here or on the command line, e.g. `cell.garment.color=red`.
defaults:
  - sim_base
  - _self_
