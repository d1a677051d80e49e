# @package _global_
# LP0AP1 (paper appendix): ResNet-34, Adam 1e-4 (L2 1e-5), batch 4, 100 epochs, best validation checkpoint.
defaults:
  - override /model: pick_fcn
data:
  batch_size: 4
trainer:
  max_epochs: 100
