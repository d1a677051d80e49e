# CRL (coverage reward learning): needs --ckpt of a crl run; scores RAND-style samples, runs the best.
# Parameters, defaults and accepted ranges: train.learned_policies.CRLParams (registered as policy_defaults/crl).
defaults:
  - /policy_defaults@_here_: crl
  - _self_

_target_: train.learned_policies.CRLPolicy.for_cell
