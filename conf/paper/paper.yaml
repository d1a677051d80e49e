# The paper's sizes (ResNet-34 at the crops' full resolution, 100 epochs): for a GPU (trainer=gpu).
description: the paper's sizes; wants a GPU
seed: 0
overrides: []
rand: {n: 4402, reset_every: 100}
train_overrides: [trainer=gpu, trainer.max_epochs=100]
dagger:
  demonstrations: {policy: oracle, labeler: oracle, n: 108}
  rounds:
    - {policy: lp0ap1, labeler: oracle, n: 139}
    - {policy: lp0ap1, labeler: oracle, n: 139}
    - {policy: lp0ap1, labeler: oracle, n: 138}
fold_demos: {episodes: 2}
drops: {n: 200, reset_every: 10}
flatten: {trials: 10, max_actions: 100, policies: [rand, aep, oracle, idyn, kp, crl, lp0ap1, drop]}
ablations: {trials: 10, max_actions: 100}
# fold: at most 100 flattening actions (A-ASM) and then the 3 folds of the sim demonstration
fold: {trials: 5, max_actions: 103, policies: [fold_oracle, asm, lp0lp1, a_asm]}
