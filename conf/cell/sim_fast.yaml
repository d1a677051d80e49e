# The fast cell: the cloth before calibration, stiff (1.5 mm shell) on a slippery mat, in jaws that
# never slip. Too easy to flatten (RAND and AEP reach far above the paper's real-cell figures:
# README), but its crumples and pulls settle sooner; quick experiments and tests that do not need
# realism use it, e.g. `python -m collect rand --n 100 cell=sim_fast`.
defaults:
  - sim_base
  - _self_

garment:
  thickness: 0.0015
physics:
  mat_friction: 0.8
  mat_priority: 0
  cone: pyramidal
tool:
  grasp_strength: 0.0
