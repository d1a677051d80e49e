# @package _global_
# LP0LP1 (paper appendix): LP0AP1's FCN with 2 output heatmaps, ResNet-34, Adam 1e-4 (L2 1e-5), batch 4, 100 epochs.
# The best validation checkpoint is kept; data.val_fraction=0 trains on every demonstration, as the paper (profile paper).
defaults:
  - override /model: fold_fcn
data:
  batch_size: 4
trainer:
  max_epochs: 100
