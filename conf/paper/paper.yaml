# The paper's training as its appendix and code give it: ResNet-34 at the crops' full resolution (320 px for the
# heatmap FCNs, 360 px for IDYN and CRL), 100 epochs, Adam 1e-4 (L2 1e-5), batch 4 (FCNs) or 16 (IDYN, CRL), and the
# heatmap FCNs as the paper code's Resnet34_8s (layer3/layer4 dilated, output stride 8). Sized for a GPU (trainer=gpu).
# ImageNet weights: set `pretrained` to a local torchvision resnet34 weights file (none is downloaded).
description: the paper's sizes; wants a GPU
seed: 0
overrides: []
rand: {n: 4402, reset_every: 100}
train_overrides: [trainer=gpu, trainer.max_epochs=100, data.resolution=null]
experiment_overrides:
  lp0ap1: [model.net.decoder=dilated8]
  kp: [model.net.decoder=dilated8]
  lp0lp1: [model.net.decoder=dilated8, data.val_fraction=0]  # both demonstrations, the last epoch: as the paper
pretrained: null
dagger:
  demonstrations: {policy: oracle_aep, labeler: oracle_aep, n: 108}
  rounds:
    - {policy: lp0ap1, labeler: oracle_aep, n: 139}
    - {policy: lp0ap1, labeler: oracle_aep, n: 139}
    - {policy: lp0ap1, labeler: oracle_aep, n: 138}
fold_demos: {episodes: 2}
drops: {n: 200, reset_every: 10}
pick_rule: {trials: 10, max_actions: 100}  # LP0AP1's pick rule, chosen on val crumples
flatten: {trials: 10, max_actions: 100, policies: [rand, aep, oracle, oracle_aep, idyn, kp, crl, lp0ap1, drop]}
ablations: {trials: 10, max_actions: 100}
# fold: at most 100 flattening actions (A-ASM) and then the 3 folds of the sim demonstration
fold: {trials: 5, max_actions: 103, policies: [fold_oracle, asm, lp0lp1, a_asm]}
