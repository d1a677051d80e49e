# KP (learned keypoints + template corner pulling): needs --ckpt of a kp_fcn run (python -m train experiment=kp ...).
# template: null captures the simulated cell's flat shirt; a real cell needs a recorded FlatTemplate .npz.
_target_: train.policies.KPPolicy.for_cell
ckpt: ???
template: null
threshold: 0.2
min_error_px: 10.0
