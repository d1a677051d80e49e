# LP0LP1 (learned fold pick and place): needs --ckpt of a fold_fcn run; episodes start from the flat shirt.
# Parameters, defaults and accepted ranges: train.learned_policies.LP0LP1Params (registered as policy_defaults/lp0lp1).
defaults:
  - /policy_defaults@_here_: lp0lp1
  - _self_

_target_: train.learned_policies.LP0LP1Policy.for_cell
