# @package _global_
# KP (paper appendix): ResNet-34, Adam 1e-4 (L2 1e-5), batch 4, 100 epochs, best validation checkpoint.
defaults:
  - override /model: kp_fcn
data:
  batch_size: 4
trainer:
  max_epochs: 100
