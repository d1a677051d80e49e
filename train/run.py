"""One training run from a composed config: data split, model, Lightning trainer, outputs.

Outputs in the run directory: `config.yaml` (resolved), `logs/` (CSV metrics), `checkpoints/best.ckpt`
(lowest validation loss; carries the model name and network config for `train.policies`),
`checkpoints/last.ckpt` (the last finished epoch) and `metrics.json`.

A run stopped part way resumes from `last.ckpt` when trained again into the same directory with the
same config, and ends with the weights of a run that never stopped: each epoch's order and
augmentations are drawn from (seed, epoch) alone. A directory holding a run of another config is
refused, so nothing in it is overwritten.

A split with no validation episode (one episode, or `data.val_fraction=0`) trains without
validation: `metrics.json` records `"validation": "none"`, the checkpoint is the last epoch's and
no `*val*` figure is reported (none would measure held-out data).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import DictConfig, OmegaConf

from collect.paths import conf_dir
from torch.utils.data import DataLoader, Sampler, Subset

from datasets.schema import DatasetError
from datasets.torch_data import as_float, collate, worker_init_fn
from train.config import TrainError, check_config, root_cause


def _held_out(episode_id: str, fraction: float) -> bool:
    """Whole episodes to validation, by a hash of their id: stable as a dataset grows."""
    return int(hashlib.sha256(episode_id.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF < fraction


def split(train_full, val_full, fraction: float, max_samples: int | None):
    """Train items from `train_full`, validation items from `val_full` (they may differ in length:
    an augmented dataset can hold several copies of a sample), split by whole episodes."""
    episodes = sorted({train_full.key(i)[0] for i in range(len(train_full))})
    held = {e for e in episodes if _held_out(e, fraction)}
    # Few episodes: the hash may hold out none or all of them; keep one on each side.
    if len(episodes) == 1:
        held = set()  # train on it; validation falls back to its first item
    elif fraction > 0 and episodes:
        if not held:
            held = {episodes[-1]}
        elif held == set(episodes):
            held.discard(episodes[0])
    train_idx = [i for i in range(len(train_full)) if train_full.key(i)[0] not in held]
    val_idx = [i for i in range(len(val_full)) if val_full.key(i)[0] in held]
    if max_samples:
        train_idx = train_idx[:max_samples]
    if not train_idx:
        raise TrainError("the training split is empty: add data, or lower data.val_fraction")
    return Subset(train_full, train_idx), Subset(val_full, val_idx)  # val may be empty: no validation


class EpochShuffle(Sampler[int]):
    """A new order of the training items every epoch, drawn from (seed, epoch) alone, so that a run
    resumed at epoch k sees the order an unbroken run saw there (a generator carried across epochs
    would restart at epoch 0's). The epoch is read when an epoch's iterator starts, and also set on
    the dataset, which draws its augmentations from (seed, epoch, item): Lightning creates the
    iterator of a resumed run's first epoch, and prefetches from it, before any epoch hook runs."""

    def __init__(self, n: int, seed: int, epoch: Callable[[], int], dataset):
        self.n, self.seed, self.epoch, self.dataset = n, seed, epoch, dataset

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        epoch = self.epoch()
        self.dataset.set_epoch(epoch)
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([self.seed, epoch]).generate_state(1)[0]))
        return iter(torch.randperm(self.n, generator=g).tolist())


class CurrentEpoch(L.Callback):
    """The epoch about to run, for `EpochShuffle`: the epochs processed so far. Lightning's
    `current_epoch` (epochs completed) still reads one less when a resumed run's first iterator is
    made."""

    def __init__(self):
        self.trainer = None

    def setup(self, trainer, pl_module, stage):
        self.trainer = trainer

    def __call__(self) -> int:
        return int(self.trainer.fit_loop.epoch_progress.current.processed) if self.trainer is not None else 0


class FoldcellCheckpoint(L.Callback):
    """Stores what a policy needs to rebuild the network from a checkpoint alone."""

    def __init__(self, model_cfg: dict, resolution: int, crop: int):
        self.meta = {"model": model_cfg["name"], "net": model_cfg["net"], "resolution": resolution, "crop": crop}

    def on_save_checkpoint(self, trainer, pl_module, checkpoint):
        checkpoint["foldcell"] = dict(self.meta)


@torch.no_grad()
def error_distribution(module, ckpt: str, loader) -> dict[str, float]:
    """The best checkpoint's per-point (or per-sample) validation errors: mean, std and count."""
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    module.load_state_dict(state)
    module.eval()
    errors = torch.cat([module.loss_and_errors(as_float({k: v.to(module.device) for k, v in batch.items()}))[1].float().cpu() for batch in loader])
    return _distribution(f"best_val_{module.metric}", errors)


def _distribution(name: str, errors: torch.Tensor | None) -> dict[str, float]:
    if errors is None or errors.numel() == 0:
        return {f"{name}_n": 0}
    return {f"{name}_mean": float(errors.mean()), f"{name}_std": float(errors.std(unbiased=False)), f"{name}_n": int(errors.numel())}


@torch.no_grad()
def mean_target_baseline(module, train_loader, val_loader) -> dict[str, float]:
    """Validation errors of always answering the training split's mean target (per point: collar,
    pick, place, ...): the floor a model has to beat, in the units of its own errors."""
    total = count = None
    for batch in train_loader:
        true, has = module.targets(as_float(batch))
        weight = has.unsqueeze(2).to(true.dtype)
        total = (true * weight).sum(0) + (0 if total is None else total)
        count = weight.sum(0) + (0 if count is None else count)
    errors = None
    if total is not None:
        mean = total / count.clamp(min=1)
        errors = torch.cat([(true - mean).norm(dim=2)[has] for true, has in (module.targets(as_float(b)) for b in val_loader)])
    return _distribution(f"baseline_val_{module.metric}", errors)


def _resumable(out: Path, config: str) -> str | None:
    """The checkpoint to resume from: `out` holds a stopped (or finished) run of this very config.
    Another config's run there is refused rather than overwritten."""
    last = out / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None
    saved = out / "config.yaml"
    if not saved.is_file() or saved.read_text() != config:
        raise TrainError(f"{out}: holds a training run of another config (its config.yaml); re-run that config to resume it, "
                         "or train into another directory")
    print(f"resuming {out} from {last}")  # Lightning loads it (and says so); no second read here
    return str(last)


def fit(cfg: DictConfig, out: Path) -> dict:
    out = Path(out)
    check_config(cfg)
    data = cfg.data
    root = Path(str(data.path))
    config = OmegaConf.to_yaml(cfg, resolve=True)
    resume = _resumable(out, config)
    if resume and (out / "metrics.json").is_file():
        print(f"{out}: already trained with this config; its metrics.json stands")
        return json.loads((out / "metrics.json").read_text())
    L.seed_everything(int(cfg.seed), workers=True)
    make = instantiate(cfg.model.dataset)
    try:
        train_full = make(root, augment=bool(data.augment), seed=int(cfg.seed), resolution=data.resolution)
        val_full = make(root, augment=False, seed=int(cfg.seed), resolution=data.resolution)
    except DatasetError as err:
        raise TrainError(f"model {cfg.model.name}: {err}") from err
    train_ds, val_ds = split(train_full, val_full, float(data.val_fraction), data.max_samples)
    validation = len(val_ds) > 0
    net = instantiate(cfg.model.net)  # a wrong weights file fails here, before any training
    module = instantiate(cfg.model.module)(model=net, optimizer=instantiate(cfg.optimizer))
    loader = dict(batch_size=int(data.batch_size), num_workers=int(data.num_workers), worker_init_fn=worker_init_fn,
                  persistent_workers=int(data.num_workers) > 0, collate_fn=collate)
    epoch = CurrentEpoch()
    train_loader = DataLoader(train_ds, sampler=EpochShuffle(len(train_ds), int(cfg.seed), epoch, train_full), **loader)
    val_loader = DataLoader(val_ds, shuffle=False, **loader) if validation else None
    # Without validation episodes the checkpoint is the last epoch's (nothing held out to pick a best by).
    best = ModelCheckpoint(dirpath=out / "checkpoints", filename="best", monitor="val_loss" if validation else None, mode="min", save_top_k=1,
                           save_last=True)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    try:
        trainer = L.Trainer(**OmegaConf.to_container(cfg.trainer, resolve=True), logger=instantiate(cfg.logger, save_dir=str(out)),
                            callbacks=[best, FoldcellCheckpoint(model_cfg, train_full.resolution, train_full.crop_side), epoch],
                            default_root_dir=str(out), enable_model_summary=False)
    except (TypeError, ValueError) as err:  # a trainer key or value Lightning does not take
        raise TrainError(f"trainer: {root_cause(err)}") from None
    (out / "config.yaml").write_text(config)
    trainer.fit(module, train_loader, val_loader, ckpt_path=resume)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    if validation:
        if best.best_model_path:
            metrics.update(error_distribution(module, best.best_model_path, val_loader))
        metrics.update(mean_target_baseline(module, train_loader, val_loader))
    else:
        metrics = {k: v for k, v in metrics.items() if "val" not in k}
    result = {
        "model": cfg.model.name,
        "validation": "held-out episodes" if validation else "none",
        "train_samples": len(train_ds),
        "val_samples": len(val_ds),
        "epochs": trainer.current_epoch,
        "best_checkpoint": best.best_model_path,
        **({"best_val_loss": float(best.best_model_score) if best.best_model_score is not None else None} if validation else {}),
        **metrics,
    }
    if trainer.is_global_zero:  # under DDP every rank gets here; one writes
        (out / "metrics.json").write_text(json.dumps(result, indent=1))
    return result


def train_round(dataset: Path, overrides: list[str] | tuple[str, ...] = (), out_root: str | Path = "runs/dagger/train") -> str:
    """A DAgger recipe's `train` step: fit on dataset version `dataset` with the train config and
    `overrides` (e.g. ["experiment=lp0ap1"]) into `out_root/<version name>`, and return its best
    checkpoint, which the next round's policy runs. A run already finished there is reused, so a
    recipe that stopped part way resumes without training again."""
    from hydra import compose, initialize_config_dir

    dataset = Path(dataset)
    out = Path(out_root) / dataset.name
    done = out / "metrics.json"
    if done.exists():
        ckpt = json.loads(done.read_text()).get("best_checkpoint")
        if ckpt and Path(ckpt).is_file():
            return ckpt
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"data.path={dataset}", *overrides])
    out.mkdir(parents=True, exist_ok=True)
    result = fit(cfg, out)
    if not result["best_checkpoint"]:
        raise TrainError(f"training on {dataset} saved no checkpoint")
    return result["best_checkpoint"]
