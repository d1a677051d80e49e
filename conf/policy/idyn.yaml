# IDYN (inverse dynamics toward the flat template): needs --ckpt of an idyn run; a real cell needs policy.template=PATH.npz.
# Parameters, defaults and accepted ranges: train.learned_policies.IDYNParams (registered as policy_defaults/idyn).
defaults:
  - /policy_defaults@_here_: idyn
  - _self_

_target_: train.learned_policies.IDYNPolicy.for_cell
