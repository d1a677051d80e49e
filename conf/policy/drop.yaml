# DROP (paper): a centre-of-mass drop below the coverage policy.drop_below (fitted by `python -m evaluate drop-fit`; the paper's 45 %), LP0AP1 above; needs --ckpt of a pick_fcn run.
# Parameters, defaults and accepted ranges: train.learned_policies.DropParams (registered as policy_defaults/drop).
defaults:
  - /policy_defaults@_here_: drop
  - _self_

_target_: train.learned_policies.DropLP0AP1Policy.for_cell
