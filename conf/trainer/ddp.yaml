# Lightning DDP across every visible GPU, bf16 mixed precision.
max_epochs: 100
accelerator: gpu
devices: -1
strategy: ddp
precision: bf16-mixed
log_every_n_steps: 10
