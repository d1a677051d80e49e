# IDYN (inverse dynamics toward the flat template): needs --ckpt of an idyn run (python -m train experiment=idyn ...).
# template: null captures the simulated cell's flat shirt; a real cell needs a recorded FlatTemplate .npz.
_target_: train.policies.IDYNPolicy.for_cell
ckpt: ???
template: null
