max_epochs: 100
accelerator: cpu
devices: 1
precision: 32-true
log_every_n_steps: 10
deterministic: true
