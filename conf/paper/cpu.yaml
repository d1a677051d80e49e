# The paper's protocol with models sized for a laptop CPU (ResNet-18 at 128 px, IDYN a ResNet-34 at 192, LP0LP1 at 320;
# LP0AP1 and LP0LP1 20 epochs, the others 4); target <= 4 h on 2 cores.
description: the paper's data and trial counts, CPU-sized models (ResNet-18, 128 px; IDYN ResNet-34 192, LP0LP1 320 px)
seed: 0
overrides: []
rand: {n: 4402, reset_every: 100}
train_overrides: [model.net.backbone=resnet18, data.resolution=128, data.num_workers=2, trainer.max_epochs=4]
# LP0AP1's epochs chosen on val (4, 10 or 20 at 128 px: docs/results/2026-12-22-cpu-budget-val.md)
# KP's 4 epochs chosen on val over 10 (docs/results/2026-12-22-cpu-budget-val-kp.md); CRL's 4 too, 10 giving
# the same epoch-0 model (docs/results/2026-12-25-cpu-budget-val-crl.md); IDYN's 4 too, 10 giving the same
# epoch-1 model and its last epoch no better (docs/results/2026-12-25-cpu-budget-val-idyn.md)
# KP's ResNet-18 at 128 px kept over 192 px and over ResNet-34 (docs/results/2026-12-25-cpu-budget-val-kp-size.md)
# LP0LP1's ResNet-18 at 320 px for 20 epochs, over 128 px, 4-100 epochs and ResNet-34
# (docs/results/2026-12-25-cpu-budget-val-lp0lp1.md); one demonstration to learn from and the other to pick the
# epoch, over both for 10, 20 or 40 epochs (docs/results/2026-12-25-cpu-budget-val-lp0lp1-demos.md)
# IDYN at 192 px over 128, CRL at 128 over 192 (docs/results/2026-12-25-cpu-budget-val-idyn-crl-size.md)
# LP0AP1's ResNet-18 at 128 px kept over 192 px and ResNet-34; CRL's ResNet-18 over ResNet-34; IDYN's ResNet-34
# over ResNet-18 by the val rule, +0.2 points, a tie (docs/results/2026-12-25-cpu-budget-val-backbones.md)
experiment_overrides:
  lp0ap1: [trainer.max_epochs=20]
  idyn: [data.resolution=192, model.net.backbone=resnet34]
  lp0lp1: [data.resolution=320, trainer.max_epochs=20]
dagger:
  demonstrations: {policy: oracle_aep, labeler: oracle_aep, n: 108}
  rounds:
    - {policy: lp0ap1, labeler: oracle_aep, n: 139}
    - {policy: lp0ap1, labeler: oracle_aep, n: 139}
    - {policy: lp0ap1, labeler: oracle_aep, n: 138}
fold_demos: {episodes: 2}
drops: {n: 200, reset_every: 10}
pick_rule: {trials: 5, max_actions: 100}  # LP0AP1's pick rule, chosen on val crumples (5 trials: keeps the run near 2 h 30 min on 2 cores)
flatten: {trials: 10, max_actions: 100, policies: [rand, aep, oracle, oracle_aep, idyn, kp, crl, lp0ap1, drop]}
ablations: {trials: 10, max_actions: 100}
# fold: at most 100 flattening actions (A-ASM) and then the 3 folds of the sim demonstration
fold: {trials: 5, max_actions: 103, policies: [fold_oracle, asm, lp0lp1, a_asm]}
