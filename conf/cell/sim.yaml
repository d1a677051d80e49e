# The simulated cell (MuJoCo flex T-shirt). Every field and its default is defined once, in
# collect/config.py (SimCellConfig), and registered as `cell/sim_base`; override any of them here
# or on the command line, e.g. `cell.garment.color=red cell.garment.spacing=0.03`.
defaults:
  - sim_base
  - _self_
