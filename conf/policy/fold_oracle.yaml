# The fold demonstrator (sim only): the T-shirt fold sequence (sleeves in, body in half) on privileged state, from the flat shirt at a random pose; stands in for HUMAN folding.
# Parameters, defaults and accepted ranges: collect.fold.FoldOracleParams (registered as policy_defaults/fold_oracle).
defaults:
  - /policy_defaults@_here_: fold_oracle
  - _self_

_target_: collect.fold.FoldOraclePolicy.for_cell
