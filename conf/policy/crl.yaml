# CRL (coverage reward learning): needs --ckpt of a crl run; scores RAND-style samples, runs the best.
_target_: train.policies.CRLPolicy.for_cell
ckpt: ???
samples: 10000
