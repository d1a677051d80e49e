"""One training run from a composed config: data split, model, Lightning trainer, outputs.

Outputs in the run directory: `config.yaml` (resolved), `dataset.json` (the training dataset's path,
manifest hash and splits), `logs/` (CSV metrics), `checkpoints/best.ckpt` (lowest validation loss;
carries the model name, network settings, weights hash and dataset for `train.learned_policies`, see
`train.checkpoints`), `checkpoints/last.ckpt` (the last finished epoch) and `metrics.json`.

A run stopped part way resumes from `last.ckpt` when trained again into the same directory with the
same config and dataset version, and ends with the weights of a run that never stopped: each epoch's
order and augmentations are drawn from (seed, epoch) alone. A directory holding a run of another
config, or of another version of the dataset, is refused, so nothing in it is overwritten.

A split with no validation episode (one episode, or `data.val_fraction=0`) trains without
validation: `metrics.json` records `"validation": "none"`, the checkpoint is the last epoch's and
no `*val*` figure is reported (none would measure held-out data).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, Sampler, Subset

from collect.paths import conf_dir
from collect.recording.files import write_atomic
from collect.recording.workers import root_cause
from datasets.schema import DatasetError
from datasets.torch_data import as_float, collate, worker_init_fn
from train.checkpoints import (
    CheckpointError,
    check_metadata,
    load_checkpoint,
    network_weights,
    weights_sha256,
)
from train.config import TrainError, check_config, hydra_value


def _held_out(key: str, fraction: float) -> bool:
    """Whole episodes to validation, by a hash of their key: stable as a dataset grows."""
    return int(hashlib.sha256(key.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF < fraction


def split(train_full, val_full, fraction: float, max_samples: int | None):
    """Train items from `train_full`, validation items from `val_full` (they may differ in length:
    an augmented dataset can hold several copies of a sample), split by whole episodes. Episodes
    are held out and ordered by `episode_key` (their content), not by id: the same episodes logged
    at another commit give the same split."""
    episodes = sorted({train_full.key(i)[0] for i in range(len(train_full))}, key=train_full.episode_key)
    held = {e for e in episodes if _held_out(train_full.episode_key(e)[0], fraction)}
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


class LastEpochCheckpoint(ModelCheckpoint):
    """`checkpoints/last.ckpt` at the end of every epoch, the state a stopped run resumes from.
    Lightning's own `save_last=True` rewrites last.ckpt only in an epoch that saved a new best."""

    def __init__(self, dirpath: Path):
        super().__init__(dirpath=dirpath, filename="last", monitor=None, save_top_k=1, enable_version_counter=False)

    @property
    def state_key(self) -> str:
        return self._generate_state_key(checkpoint="last_epoch")  # not the best checkpoint's key, whatever it monitors


def checkpoint_callbacks(dirpath: Path, validation: bool) -> tuple[ModelCheckpoint, LastEpochCheckpoint]:
    """`best.ckpt`, the lowest validation loss (without validation episodes, the last epoch's: nothing
    is held out to pick a best by), and `last.ckpt`, the last finished epoch."""
    best = ModelCheckpoint(
        dirpath=dirpath, filename="best", monitor="val_loss" if validation else None, mode="min", save_top_k=1
    )
    return best, LastEpochCheckpoint(dirpath)


class FoldcellCheckpoint(L.Callback):
    """Stores what a policy needs to rebuild the network from a checkpoint alone, as plain values
    (`train.checkpoints` reads them), and where its weights came from: their hash and the dataset."""

    def __init__(self, model_cfg: dict, resolution: int, crop: int, dataset: dict):
        # No `_target_`: the model name alone picks the class when the checkpoint is loaded.
        net = {k: v for k, v in model_cfg["net"].items() if k != "_target_"}
        self.meta = {
            "model": model_cfg["name"],
            "net": net,
            "resolution": resolution,
            "crop": crop,
            "dataset": dict(dataset),
        }
        try:
            check_metadata(self.meta)  # a run whose checkpoints a policy would refuse fails before training
        except CheckpointError as why:
            raise TrainError(f"model {model_cfg['name']}: {why} (a policy would refuse its checkpoints)") from None

    def on_save_checkpoint(self, trainer, pl_module, checkpoint):
        weights = network_weights(checkpoint["state_dict"])
        checkpoint["foldcell"] = {**self.meta, "weights_sha256": weights_sha256(weights)}


def dataset_record(root: Path) -> dict:
    """The training dataset as checkpoints and runs record it: path, manifest hash, splits (None
    when its manifest has no such field)."""
    from datasets.build import load_manifest, manifest_digest  # at call time: keeps mcap out of start-up

    try:
        manifest = load_manifest(Path(root))
    except DatasetError as err:
        raise TrainError(str(err)) from err
    if manifest is None:
        return {"path": str(Path(root).resolve()), "manifest_sha256": None, "splits": None}
    splits = manifest.get("splits")
    return {
        "path": str(Path(root).resolve()),
        "manifest_sha256": manifest.get("manifest_sha256") or manifest_digest(manifest),
        "splits": list(splits) if isinstance(splits, list) else None,
    }


@torch.no_grad()
def error_distribution(module, ckpt: str, loader) -> dict[str, float]:
    """The best checkpoint's per-point (or per-sample) validation errors: mean, std and count."""
    state = load_checkpoint(ckpt)["state_dict"]
    module.load_state_dict(state)
    module.eval()
    errors = torch.cat(
        [
            module.loss_and_errors(as_float({k: v.to(module.device) for k, v in batch.items()}))[1].float().cpu()
            for batch in loader
        ]
    )
    return _distribution(f"best_val_{module.metric}", errors)


def _distribution(name: str, errors: torch.Tensor | None) -> dict[str, float]:
    if errors is None or errors.numel() == 0:
        return {f"{name}_n": 0}
    return {
        f"{name}_mean": float(errors.mean()),
        f"{name}_std": float(errors.std(unbiased=False)),
        f"{name}_n": int(errors.numel()),
    }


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
        errors = []
        for b in val_loader:
            b = as_float(b)
            errors.append(module.errors(mean.expand_as(module.targets(b)[0]), b))
        errors = torch.cat(errors)
    return _distribution(f"baseline_val_{module.metric}", errors)


DATASET_FILE = "dataset.json"  # beside config.yaml: the dataset version a run trains on


def recorded_dataset(out: Path) -> dict | None:
    """The dataset a run in `out` recorded (None: no run there, or one from before runs recorded it)."""
    path = Path(out) / DATASET_FILE
    try:
        record = json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _resumable(out: Path, config: str, dataset: dict) -> str | None:
    """The checkpoint to resume from: `out` holds a stopped (or finished) run of this very config
    and dataset version. Another config's run there, or a run on another version of the dataset, is
    refused rather than overwritten."""
    last = out / "checkpoints" / "last.ckpt"
    if not last.is_file():
        return None
    saved = out / "config.yaml"
    if not saved.is_file() or saved.read_text() != config:
        raise TrainError(
            f"{out}: holds a training run of another config (its config.yaml); re-run that config to resume it, "
            "or train into another directory"
        )
    recorded = recorded_dataset(out)
    if recorded is not None and recorded.get("manifest_sha256") != dataset["manifest_sha256"]:
        raise TrainError(
            f"{out}: holds a training run on another version of {dataset['path']} (manifest "
            f"{str(recorded.get('manifest_sha256'))[:12]}, now {str(dataset['manifest_sha256'])[:12]}); "
            "train into another directory"
        )
    print(f"resuming {out} from {last}")
    return str(last)


@contextlib.contextmanager
def lightning_notices_hidden():
    """Lightning's start-up notices (accelerators found, tips) left off the console: a refusal that
    follows is then the one line on stderr. Its warnings (a GPU found but not used) still show."""
    log = logging.getLogger("lightning.pytorch")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        log.setLevel(level)


def fit(cfg: DictConfig, out: Path) -> dict:
    out = Path(out)
    check_config(cfg)
    data = cfg.data
    root = Path(str(data.path))
    config = OmegaConf.to_yaml(cfg, resolve=True)
    dataset = dataset_record(root)
    resume = _resumable(out, config, dataset)
    if resume and (out / "metrics.json").is_file():
        print(f"{out}: already trained with this config; its metrics.json stands")
        return json.loads((out / "metrics.json").read_text())
    if resume:
        try:
            load_checkpoint(resume)  # refused in one line (code, damage) before Lightning reads it
        except CheckpointError as err:
            raise TrainError(f"cannot resume: {err}") from None
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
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
    loader = dict(
        batch_size=int(data.batch_size),
        num_workers=int(data.num_workers),
        worker_init_fn=worker_init_fn,
        persistent_workers=int(data.num_workers) > 0,
        collate_fn=collate,
    )
    epoch = CurrentEpoch()
    train_loader = DataLoader(train_ds, sampler=EpochShuffle(len(train_ds), int(cfg.seed), epoch, train_full), **loader)
    val_loader = DataLoader(val_ds, shuffle=False, **loader) if validation else None
    best, last = checkpoint_callbacks(out / "checkpoints", validation)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    try:
        with lightning_notices_hidden():
            trainer = L.Trainer(
                **OmegaConf.to_container(cfg.trainer, resolve=True),
                logger=instantiate(cfg.logger, save_dir=str(out)),
                callbacks=[
                    best,
                    last,  # after `best`: last.ckpt holds the state of this epoch's best
                    FoldcellCheckpoint(model_cfg, train_full.resolution, train_full.crop_side, dataset),
                    epoch,
                ],
                default_root_dir=str(out),
                enable_model_summary=False,
            )
    except (TypeError, ValueError) as err:  # a trainer key or value Lightning does not take
        raise TrainError(f"trainer: {root_cause(err)}") from None
    write_atomic(out / "config.yaml", config)  # whole or not at all: a resume compares it
    write_atomic(out / DATASET_FILE, json.dumps(dataset, indent=1))
    trainer.fit(
        module, train_loader, val_loader, ckpt_path=resume, weights_only=True
    )  # Lightning's own read of it: no code either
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
        "episodes_ordered_by": "content" if train_full.index.content else "episode_id (built before content hashes)",
        "train_samples": len(train_ds),
        "val_samples": len(val_ds),
        "epochs": trainer.current_epoch,
        "best_checkpoint": best.best_model_path,
        "dataset": dataset,
        **(
            {"best_val_loss": float(best.best_model_score) if best.best_model_score is not None else None}
            if validation
            else {}
        ),
        **metrics,
    }
    if trainer.is_global_zero:  # under DDP every rank gets here; one writes
        (out / "metrics.json").write_text(json.dumps(result, indent=1))
    return result


def _stale_reason(out: Path, config: str, dataset: dict) -> str | None:
    """Why the run in `out` cannot stand for training on `dataset` with `config`; None when it can,
    or when there is no run there."""
    saved, done = out / "config.yaml", out / "metrics.json"
    if not saved.is_file() and not done.is_file() and not (out / "checkpoints").is_dir():
        return None
    if not saved.is_file() or saved.read_text() != config:
        return "its config.yaml is of another training config"
    recorded = recorded_dataset(out)
    if recorded is None:
        return f"it recorded no dataset manifest hash ({DATASET_FILE}: trained before runs recorded one)"
    if recorded.get("manifest_sha256") != dataset["manifest_sha256"]:
        return (
            f"{dataset['path']} changed since it trained (manifest {str(recorded.get('manifest_sha256'))[:12]} -> "
            f"{str(dataset['manifest_sha256'])[:12]})"
        )
    if done.is_file():
        ckpt = json.loads(done.read_text()).get("best_checkpoint")
        if not ckpt or not Path(ckpt).is_file():
            return f"its best checkpoint {ckpt} is gone"
    return None


def _move_aside(out: Path) -> Path:
    """A stale run moved whole (one rename, nothing deleted) to `<out_root>/stale-<time>/<version>/`."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    aside, n = out.parent / f"stale-{stamp}" / out.name, 1
    while aside.exists():
        aside, n = out.parent / f"stale-{stamp}-{n}" / out.name, n + 1
    aside.parent.mkdir(parents=True, exist_ok=True)
    out.rename(aside)
    return aside


def train_round(
    dataset: Path, overrides: list[str] | tuple[str, ...] = (), out_root: str | Path = "runs/dagger/train"
) -> str:
    """A DAgger recipe's `train` step: fit on dataset version `dataset` with the train config and
    `overrides` (e.g. ["experiment=lp0ap1"]) into `out_root/<version name>`, and return its best
    checkpoint, which the next round's policy runs. A run there of the same resolved config on the
    same dataset manifest is reused (a recipe that stopped part way resumes without training again);
    one of another config or dataset version is moved aside to `out_root/stale-<time>/` and retrained."""

    dataset = Path(dataset)
    out = Path(out_root) / dataset.name
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(
            config_name="train", overrides=[f"data.path={hydra_value(str(dataset))}", *overrides]
        )  # any path, quoted
    config = OmegaConf.to_yaml(cfg, resolve=True)  # the text `fit` saves as config.yaml
    record = dataset_record(dataset)
    why = _stale_reason(out, config, record)
    if why is None and (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())["best_checkpoint"]
    if why is not None:
        aside = _move_aside(out)
        print(f"{out}: retraining, {why}; the earlier run is kept in {aside}")
    out.mkdir(parents=True, exist_ok=True)
    result = fit(cfg, out)
    if not result["best_checkpoint"]:
        raise TrainError(f"training on {dataset} saved no checkpoint")
    return result["best_checkpoint"]
