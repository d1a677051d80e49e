# `python -m train`: model, data, optimiser, trainer, logger; `experiment=<algorithm>` sets a
# paper algorithm's hyperparameters. Sweeps: `python -m train -m optimizer.lr=1e-3,1e-4`.
defaults:
  - model: pick_fcn
  - optimizer: adam
  - trainer: cpu
  - logger: csv
  - _self_
  - experiment: null   # after _self_: an experiment's values win over this file's defaults
  - override hydra/launcher: joblib

seed: 0
data:
  path: ???            # a dataset directory (python -m datasets build ...)
  val_fraction: 0.1    # episodes held out for validation (whole episodes, by id)
  batch_size: 4
  num_workers: 0
  augment: true
  resolution: null     # input side in pixels; null = the paper's crop (320 or 360)
  max_samples: null    # cap the training set (quick runs)

hydra:
  run:
    dir: outputs/train/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: multirun/train/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}
