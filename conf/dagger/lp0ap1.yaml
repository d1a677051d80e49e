# The paper's LP0AP1 recipe: 108 demonstration samples, then 3 DAgger rounds of on-policy
# states, all labelled by `oracle_aep` (the picks best under AEP's place, several where several are
# about as good, as the paper's people marked picks seeing AEP's place): 524 samples in all (108 + 139 + 139 + 138).
# `train` fits the pick FCN on the current dataset version before each round; that checkpoint is
# the round's policy. CPU runs: add e.g. model.net.backbone=resnet18 data.resolution=128
# trainer.max_epochs=10 to its overrides (the paper's 100 epochs of ResNet-34 want a GPU).
demonstrations: {policy: oracle_aep, labeler: oracle_aep, n: 108}
rounds:
  - {policy: lp0ap1, labeler: oracle_aep, n: 139}
  - {policy: lp0ap1, labeler: oracle_aep, n: 139}
  - {policy: lp0ap1, labeler: oracle_aep, n: 138}
train:
  _target_: train.run.train_round
  overrides: [experiment=lp0ap1]
  out_root: runs/dagger/train
