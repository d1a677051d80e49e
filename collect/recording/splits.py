"""Start-state splits: every seeded start state belongs to exactly one of `train`, `val` and `test`.

- `train`: anything a model learns from (collection runs, DAgger rollouts, DROP's drops);
- `val`: anything tuned (the cloth's calibration, epochs, image size, pick rule, thresholds);
- `test`: the reported tables.

Episode (or trial) i of a run with seed s in split k starts from `default_rng([code(k), s, i])`.
Each split's code is the first word of its seed entropy, so no two splits can draw the same start
whatever seeds they are given, while within a split trial i of every algorithm is still the same
start (paired comparisons).
"""

from __future__ import annotations

import numpy as np

SPLITS = {"train": 1, "val": 2, "test": 3}
UNRECORDED = "unrecorded"  # the split of a run, dataset or checkpoint made before splits were recorded


class SplitError(ValueError):
    """An unknown split name."""


def check_split(name: str, flag: str = "--split") -> str:
    if name not in SPLITS:
        raise SplitError(f"{flag}={name!r}: unknown split; expected one of {', '.join(SPLITS)}")
    return name


def start_rng(split: str, seed: int, index: int) -> np.random.Generator:
    """The generator of episode `index`'s start state (and its policy's randomness) in `split`."""
    return np.random.default_rng([SPLITS[check_split(split)], seed, index])


def stream_text(split: str, seed: int) -> str:
    """How trial i's start was drawn, for tables; runs made before splits used (seed, i) alone."""
    if split in SPLITS:
        return f"the {split} split: default_rng([{SPLITS[split]}, {seed}, i])"
    return f"default_rng([{seed}, i]), split {UNRECORDED}"
