"""The train config's keys and the checks a run passes before anything is loaded or trained.

Kept apart from `train.run` (torch, Lightning), so `python -m train` refuses a bad config at once.
"""

from __future__ import annotations

import re
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from collect.recording.workers import root_cause
from datasets.schema import MANIFEST_FILE


class TrainError(ValueError):
    """A run that cannot start: the message names the setting and what was expected."""


ROOT_KEYS = {"model", "optimizer", "trainer", "logger", "seed", "data"}
DATA_KEYS = {"path", "val_fraction", "batch_size", "num_workers", "augment", "resolution", "max_samples"}


def _number(key: str, value, kind=float, lo=None, lo_open=False, hi=None, optional=False):
    """A config value checked for its type and range; a TrainError naming `key` otherwise."""
    if value is None and optional:
        return None
    ok = (
        not isinstance(value, bool)
        and isinstance(value, (int, float))
        and value == value
        and abs(value) != float("inf")
    )
    if ok and kind is int:
        ok = float(value).is_integer()
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        what = "an integer" if kind is int else "a number"
        bounds = ([f"{'>' if lo_open else '>='} {lo}"] if lo is not None else []) + (
            [f"<= {hi}"] if hi is not None else []
        )
        raise TrainError(
            f"{key}={value!r}: "
            f"expected {what}{' ' + ' and '.join(bounds) if bounds else ''}{' or null' if optional else ''}"
        )
    return kind(value)


def check_config(cfg: DictConfig) -> None:
    """Refuse what would fail (or silently mislead) later, one line naming the key."""
    unknown = sorted(set(cfg) - ROOT_KEYS)
    if unknown:
        raise TrainError(f"unknown key(s) {unknown} (from +key=value?); expected some of {sorted(ROOT_KEYS)}")
    unknown = sorted(set(cfg.data) - DATA_KEYS)
    if unknown:
        raise TrainError(f"data: unknown key(s) {unknown}; expected some of {sorted(DATA_KEYS)}")
    if OmegaConf.is_missing(cfg.data, "path"):
        raise TrainError(
            "data.path: missing; give the dataset directory, "
            "e.g. data.path=data/rand (python -m datasets build makes one)"
        )
    data = cfg.data
    root = Path(str(data.path))
    if not (root / MANIFEST_FILE).exists():
        raise TrainError(
            f"data.path={root}: not a dataset directory (no {MANIFEST_FILE}); build one with `python -m datasets build`"
        )
    _number("data.val_fraction", data.val_fraction, lo=0, hi=1)
    _number("data.batch_size", data.batch_size, int, lo=1)
    _number("data.num_workers", data.num_workers, int, lo=0)
    _number("data.resolution", data.resolution, int, lo=0, lo_open=True, optional=True)
    _number("data.max_samples", data.max_samples, int, lo=1, optional=True)
    _number("seed", cfg.seed, int, lo=0)
    for key in ("max_epochs", "log_every_n_steps"):  # Lightning asserts on these mid-setup, with a traceback
        if key in cfg.trainer:
            _number(f"trainer.{key}", cfg.trainer[key], int, lo=1)
    for key in ("lr", "weight_decay"):
        if key in cfg.optimizer:
            _number(f"optimizer.{key}", cfg.optimizer[key], lo=0, lo_open=key == "lr")
    import torch  # only now: every check above runs in a second, before torch and Lightning load

    try:  # the optimiser as the module will build it: any other bad value fails here, by name
        instantiate(cfg.optimizer)([torch.nn.Parameter(torch.zeros(1))])
    except Exception as err:  # noqa: BLE001 - the optimiser's own message names the value
        raise TrainError(f"optimizer ({cfg.optimizer.get('_target_')}): {root_cause(err)}") from None
    try:  # the network as the run will build it: an unknown backbone or decoder, a missing weights file
        instantiate(cfg.model.net)
    except Exception as err:  # noqa: BLE001 - train.models' ModelError names the setting
        raise TrainError(f"model.net ({cfg.model.net.get('_target_')}): {model_error(err)}") from None


def model_error(err: BaseException) -> str:
    """The first line of the ModelError in `err`'s chain (it names the setting; what it wraps, e.g.
    torch's state-dict mismatch, does not), else of the root cause."""
    from train.models import ModelError  # at call time: keeps torch out of start-up

    e: BaseException | None = err
    while e is not None:
        if isinstance(e, ModelError):
            return str(e).strip().splitlines()[0]
        e = e.__cause__
    return root_cause(err)


def hydra_value(value: str) -> str:
    """`value` as a quoted string of Hydra's override grammar, read back exactly as it is: a path
    with non-ASCII letters (`data.path=/data/dätä`), brackets or commas, which the grammar does not
    take unquoted. A quote is escaped by a backslash, and so is each backslash just before a quote
    or at the end."""

    body = re.sub(r"(\\*)'", lambda m: m.group(1) * 2 + "\\'", value)
    body = re.sub(r"(\\+)$", lambda m: m.group(1) * 2, body)
    return f"'{body}'"
