# A-ASM (paper): LP0AP1 flattens from the crumple to the threshold C (or for policy.flatten_actions, 100), then ASM folds, in one episode;
# needs --ckpt of a pick_fcn run.
# Parameters, defaults and accepted ranges: train.learned_policies.AASMParams (registered as policy_defaults/a_asm).
defaults:
  - /policy_defaults@_here_: a_asm
  - _self_

_target_: train.learned_policies.AASMPolicy.for_cell
