# RAND: pick uniform on the garment, place uniform in the workspace within half its size.
# Parameters, defaults and accepted ranges: collect.policies.baselines.RandParams (registered as policy_defaults/rand).
defaults:
  - /policy_defaults@_here_: rand
  - _self_

_target_: collect.policies.baselines.RandomPolicy.for_cell
