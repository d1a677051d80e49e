# @package _global_
# CRL (paper appendix): ResNet-34, Adam 1e-4 (L2 1e-5), batch 16, 100 epochs, best validation checkpoint.
defaults:
  - override /model: crl
data:
  batch_size: 16
trainer:
  max_epochs: 100
