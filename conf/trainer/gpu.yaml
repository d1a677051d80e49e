max_epochs: 100
accelerator: gpu
devices: 1
precision: bf16-mixed
log_every_n_steps: 10
