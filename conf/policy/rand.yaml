# RAND (paper appendix): pick uniform on the garment, place uniform in the workspace within half its size.
_target_: collect.policies.RandomPolicy.for_cell
max_fraction: 0.5
