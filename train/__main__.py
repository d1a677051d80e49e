"""`python -m train [overrides]` (Hydra): one run, or a sweep with `-m`."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from collect.paths import conf_dir

CONF = str(conf_dir())


@hydra.main(config_path=CONF, config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float | None:
    from train.run import TrainError, fit

    try:
        result = fit(cfg, Path(HydraConfig.get().runtime.output_dir))
    except TrainError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    print(f"{result['model']}: best val_loss {result['best_val_loss']} -> {result['best_checkpoint']}")
    return result["best_val_loss"]


if __name__ == "__main__":
    main()
