# The fold demonstrator (sim only): the T-shirt fold sequence (sleeves in, body in half) on privileged state, from the flat shirt at a random pose; stands in for HUMAN folding.
# Parameters, defaults and accepted ranges: collect.policies.folding.FoldOracleParams (registered as policy_defaults/fold_oracle).
defaults:
  - /policy_defaults@_here_: fold_oracle
  - _self_

_target_: collect.policies.folding.FoldOraclePolicy.for_cell
