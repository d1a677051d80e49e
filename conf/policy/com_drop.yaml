# A centre-of-mass drop every step: the dynamic primitive of the DROP algorithm on its own (data for `evaluate drop-fit`).
# No parameters (collect.policies.baselines.ComDropPolicy).
defaults:
  - /policy_defaults@_here_: com_drop
  - _self_

_target_: collect.policies.baselines.ComDropPolicy.for_cell
