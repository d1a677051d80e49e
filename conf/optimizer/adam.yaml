# The paper's optimiser: Adam, lr 1e-4, L2 1e-5.
_target_: torch.optim.Adam
_partial_: true
lr: 1.0e-4
weight_decay: 1.0e-5
