# LP0LP1 (learned fold pick and place): needs --ckpt of a fold_fcn run (python -m train experiment=lp0lp1 ...).
# Episodes start from the flat shirt and end after `actions` folds.
_target_: train.policies.LP0LP1Policy.for_cell
ckpt: ???
actions: 4
