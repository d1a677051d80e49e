"""Checkpoints in the training format (conf/model/<model>.yaml's net at ResNet-18) with seeded random
weights, for the tests of what loads and runs them: policies, evaluations, sweeps."""

from __future__ import annotations

from pathlib import Path

import pytest

_NETS = {
    "pick_fcn": ({"_target_": "train.models.HeatmapFCN", "out_channels": 1}, 320),
    "crl": ({"_target_": "train.models.CoverageCRL"}, 360),
}


def random_checkpoint(path: Path, model: str = "pick_fcn", seed: int = 0, **meta) -> Path:
    """A `model` checkpoint at `path` (64 px input) with random weights from `seed`; `meta` adds to
    or replaces its `foldcell` record (e.g. `dataset=` for its provenance)."""
    torch = pytest.importorskip("torch")
    from train.models import CoverageCRL, HeatmapFCN

    net_cfg, crop = _NETS[model]
    torch.manual_seed(seed)
    net = (HeatmapFCN(1, "resnet18", None) if model == "pick_fcn" else CoverageCRL("resnet18")).eval()
    record = {
        "model": model,
        "net": {**net_cfg, "backbone": "resnet18", "pretrained": None},
        "resolution": 64,
        "crop": crop,
        **meta,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": {f"model.{k}": v for k, v in net.state_dict().items()}, "foldcell": record}, path)
    return path
