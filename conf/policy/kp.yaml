# KP (learned keypoints + template corner pulling): needs --ckpt of a kp_fcn run; a real cell needs policy.template=PATH.npz.
# Parameters, defaults and accepted ranges: train.learned_policies.KPParams (registered as policy_defaults/kp).
defaults:
  - /policy_defaults@_here_: kp
  - _self_

_target_: train.learned_policies.KPPolicy.for_cell
