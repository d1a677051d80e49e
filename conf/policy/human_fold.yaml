# HUMAN folding: the human policy with policy.primitive=fold, as a folding policy (evaluate fold --policies human_fold).
# Parameters, defaults and accepted ranges: collect.policies.human.HumanFoldParams (registered as policy_defaults/human_fold).
defaults:
  - /policy_defaults@_here_: human_fold
  - _self_

_target_: collect.policies.human.HumanFoldPolicy.for_cell
