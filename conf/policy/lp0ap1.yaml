# LP0AP1 (learned pick, analytic place): needs --ckpt of a pick_fcn run (python -m train experiment=lp0ap1 ...).
_target_: train.policies.LP0AP1Policy.for_cell
ckpt: ???
threshold: 0.1
