"""LightningModules: the paper's losses and metrics around the pure models of `train.models`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import lightning as L
import torch
from torch import nn

from datasets.torch_data import DYNAMICS_CROP, HEATMAP_CROP, as_float
from train.models import CoverageCRL, HeatmapFCN, SiameseIDYN


def heatmap_peaks(maps: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, 2) pixel (u, v) of each channel's maximum."""
    b, c, h, w = maps.shape
    idx = maps.flatten(2).argmax(2)
    return torch.stack([idx % w, idx // w], dim=2).float()


class _Base(L.LightningModule):
    def __init__(self, model: nn.Module, optimizer: Callable[..., torch.optim.Optimizer]):
        super().__init__()
        self.model = model
        self.optimizer_factory = optimizer

    def on_after_batch_transfer(self, batch, dataloader_idx):
        return as_float(batch)  # uint8 images travel to the device, become float there

    def configure_optimizers(self):
        return self.optimizer_factory(self.parameters())

    def training_step(self, batch, _):
        loss, _ = self.loss_and_metrics(batch)
        self.log("train_loss", loss, prog_bar=True, batch_size=self.batch_size(batch))
        return loss

    metric = "pixel_error"  # what `loss_and_errors` measures per point or sample

    def targets(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, K, D) true points (or values) in the units of `metric`, and the (B, K) mask of those
        labelled; `loss_and_errors` measures its predictions against these."""
        raise NotImplementedError

    def errors(self, predicted: torch.Tensor, batch) -> torch.Tensor:
        """The `metric` of (B, K, D) predictions in its units, one per labelled point: the distance
        from the true point (or value) of `targets`."""
        true, has = self.targets(batch)
        return (predicted - true).norm(dim=2)[has]

    def loss_and_metrics(self, batch) -> tuple[torch.Tensor, dict[str, Any]]:
        loss, errors = self.loss_and_errors(batch)
        return loss, {self.metric: errors.mean() if errors.numel() else torch.tensor(float("nan"))}

    def validation_step(self, batch, _):
        loss, metrics = self.loss_and_metrics(batch)
        n = self.batch_size(batch)
        self.log("val_loss", loss, prog_bar=True, batch_size=n)
        for k, v in metrics.items():
            self.log(f"val_{k}", v, batch_size=n)

    def batch_size(self, batch) -> int:
        return len(next(iter(batch.values())))


class HeatmapModule(_Base):
    """LP0AP1 / KP / LP0LP1: BCE on Gaussian targets; metric: the peaks' pixel error from the nearest label."""

    def __init__(self, model: HeatmapFCN, optimizer, crop_px: int = HEATMAP_CROP):
        super().__init__(model, optimizer)
        self.crop_px = crop_px
        self.save_hyperparameters(ignore=["model", "optimizer"])

    def loss_and_errors(self, batch):
        """BCE, and per labelled channel the distance of the predicted peak from the nearest label,
        in pixels of the crop (whatever the training resolution)."""
        logits = self.model(batch["image"])
        loss = nn.functional.binary_cross_entropy_with_logits(logits, batch["heatmap"])
        return loss, self.errors(heatmap_peaks(logits) * (self.crop_px / logits.shape[-1]), batch)

    def targets(self, batch):
        target = batch["heatmap"]
        has = target.flatten(2).amax(2) > 0.5  # channels with a label
        return heatmap_peaks(target) * (self.crop_px / target.shape[-1]), has

    def errors(self, predicted, batch):
        """Distance to the nearest label: a pick target holds a Gaussian at each of several equally
        good picks, and a prediction on any of them is right. The labels are the target's local
        maxima above 0.5."""
        target = batch["heatmap"]
        side = target.shape[-1]
        labels = (target > 0.5) & (target == nn.functional.max_pool2d(target, 3, stride=1, padding=1))
        v, u = torch.meshgrid(
            torch.arange(target.shape[-2], device=target.device),
            torch.arange(side, device=target.device),
            indexing="ij",
        )
        at = predicted * (side / self.crop_px)  # in the target's pixels
        d = ((u - at[..., 0, None, None]) ** 2 + (v - at[..., 1, None, None]) ** 2).sqrt()
        nearest = d.masked_fill(~labels, float("inf")).flatten(2).amin(2) * (self.crop_px / side)
        return nearest[labels.flatten(2).any(2)]


class IDYNModule(_Base):
    """IDYN: regression of the normalised (pick, place); metric: mean l2 pixel error in the crop."""

    def __init__(self, model: SiameseIDYN, optimizer, crop_px: int = DYNAMICS_CROP):
        super().__init__(model, optimizer)
        self.crop_px = crop_px
        self.save_hyperparameters(ignore=["model", "optimizer"])

    def loss_and_errors(self, batch):
        """MSE, and the l2 distance of each predicted point (pick and place) from the true one in
        pixels of the crop (the paper's 51.1 +- 22.8 px)."""
        pick, place = self.model(batch["obs"], batch["next"])
        pred = torch.cat([pick, place], dim=1)
        loss = nn.functional.mse_loss(pred, batch["action"])
        true, has = self.targets(batch)
        return loss, (pred.view(-1, 2, 2) * self.crop_px - true).norm(dim=2)[has]

    def targets(self, batch):
        true = batch["action"].view(-1, 2, 2) * self.crop_px  # pick, place
        return true, torch.ones(true.shape[:2], dtype=torch.bool, device=true.device)


class CRLModule(_Base):
    """CRL: regression of the coverage change in [-1, 1]."""

    def __init__(self, model: CoverageCRL, optimizer):
        super().__init__(model, optimizer)
        self.save_hyperparameters(ignore=["model", "optimizer"])

    metric = "abs_error"

    def loss_and_errors(self, batch):
        """MSE, and each sample's absolute error of the coverage change (flat-shirt fractions)."""
        pred = self.model(batch["obs"], batch["action"])
        target = self.targets(batch)[0].view(-1)
        return nn.functional.mse_loss(pred, target), (pred - target).abs()

    def targets(self, batch):
        true = batch["delta"].view(-1, 1, 1)
        return true, torch.ones(true.shape[:2], dtype=torch.bool, device=true.device)
