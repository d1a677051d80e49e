# The whole chain with tiny sizes, in minutes: the test of `python -m evaluate paper`. Not a result.
description: tiny sizes; tests the pipeline, measures nothing
seed: 0
overrides: [primitives.crumple_drops=2]
rand: {n: 12, reset_every: 6}
train_overrides: [model.net.backbone=resnet18, data.resolution=64, data.num_workers=0, trainer.max_epochs=1, data.val_fraction=0.3]
dagger:
  demonstrations: {policy: oracle_aep, labeler: oracle_aep, n: 6}
  rounds:
    - {policy: lp0ap1, labeler: oracle_aep, n: 3}
fold_demos: {episodes: 2}
drops: {n: 4, reset_every: 2}
pick_rule: {trials: 1, max_actions: 3}
flatten: {trials: 1, max_actions: 3, policies: [rand, aep, oracle, oracle_aep, idyn, kp, crl, lp0ap1, drop]}
ablations: {trials: 1, max_actions: 3}
fold: {trials: 1, max_actions: 8, policies: [fold_oracle, asm, lp0lp1, a_asm]}
