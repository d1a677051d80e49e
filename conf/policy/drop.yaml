# A centre-of-mass drop every step: the dynamic primitive of the DROP algorithm.
_target_: collect.policies.DropPolicy.for_cell
