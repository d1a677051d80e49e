# A centre-of-mass drop every step: the dynamic primitive of the DROP algorithm.
# Parameters, defaults and accepted ranges: collect.policies.NoParams (registered as policy_defaults/drop).
defaults:
  - /policy_defaults@_here_: drop
  - _self_

_target_: collect.policies.DropPolicy.for_cell
