"""The paper's networks as plain `nn.Module`s, backbones from torchvision (appendix defaults).

- `HeatmapFCN`: ResNet encoder, FPN or dilated (stride 8) decoder, per-pixel sigmoid heatmaps (LP0AP1: 1 channel,
  KP: 3, LP0LP1: 2), trained with BCE on Gaussian targets.
- `SiameseIDYN`: one ResNet shared by o_t and o_t+1 (1,000-d each); pick head (2, sigmoid), then a
  place head conditioned on the predicted pick (2, sigmoid).
- `CoverageCRL`: ResNet encoding of o_t (1,000-d), the action tiled x250, FC 2000 -> 256 -> 1, tanh.
  `score_actions` encodes the image once and scores many actions through the head in batches.
Weights are random unless `pretrained` names a local weights file (nothing is downloaded).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torchvision
from torch import nn

BACKBONES = {"resnet18": torchvision.models.resnet18, "resnet34": torchvision.models.resnet34}


class ModelError(ValueError):
    """A model that cannot be built as configured (unknown backbone, weights of the wrong shape)."""


def resnet(name: str = "resnet34", pretrained: str | Path | None = None) -> nn.Module:
    if name not in BACKBONES:
        raise ModelError(f"backbone={name!r}: expected one of {sorted(BACKBONES)}")
    net = BACKBONES[name](weights=None)
    if pretrained:
        path = Path(pretrained)
        if not path.is_file():
            raise ModelError(
                f"pretrained={path}: no such weights file; weights load from a local file only (torchvision's "
                f"{name} ImageNet weights, e.g. resnet34-b627a593.pth, fetched on a machine that can download)"
            )
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state) if isinstance(state, dict) else state
        try:
            net.load_state_dict(state)
        except RuntimeError as err:
            first = str(err).splitlines()[0]
            raise ModelError(f"pretrained={path}: not {name} ImageNet weights ({first})") from err
    return net


DECODERS = ("fpn", "dilated8")


def dilate_to_stride_8(net: nn.Module) -> None:
    """ResNet layer3/layer4 with their strides replaced by dilation 2/4: features at 1/8 of the input
    (torchvision's own `replace_stride_with_dilation` refuses ResNet-18/34's BasicBlock)."""
    for layer, dilation in ((net.layer3, 2), (net.layer4, 4)):
        for module in layer.modules():
            if isinstance(module, nn.Conv2d) and module.stride == (2, 2):
                module.stride = (1, 1)
            if isinstance(module, nn.Conv2d) and module.kernel_size == (3, 3):
                module.dilation, module.padding = (dilation, dilation), (dilation, dilation)


class HeatmapFCN(nn.Module):
    """Per-pixel heatmaps from a ResNet encoder, by one of two decoders:
    - `fpn`: features at 1/32 scale, upsampled back through an FPN-style top-down path (our default);
    - `dilated8`: the paper code's Resnet34_8s, layer3/layer4 dilated to 1/8 scale, a 1x1 scoring
      conv and one bilinear upsampling."""

    def __init__(
        self, out_channels: int = 1, backbone: str = "resnet34", pretrained: str | None = None, decoder: str = "fpn"
    ):
        super().__init__()
        if decoder not in DECODERS:
            raise ModelError(f"decoder={decoder!r}: expected one of {list(DECODERS)}")
        net = resnet(backbone, pretrained)
        if decoder == "dilated8":
            dilate_to_stride_8(net)
        self.decoder = decoder
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.layers = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4])
        widths = [64, 128, 256, 512]
        if decoder == "fpn":
            self.lateral = nn.ModuleList([nn.Conv2d(w, 64, 1) for w in widths])
            self.head = nn.Sequential(
                nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(64, out_channels, 1)
            )
        else:
            self.head = nn.Conv2d(widths[-1], out_channels, 1)
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] -> logits (B, C, H, W); sigmoid gives the heatmaps."""
        size = x.shape[-2:]
        f = self.stem(x)
        feats = []
        for layer in self.layers:
            f = layer(f)
            feats.append(f)
        if self.decoder == "fpn":
            y = self.lateral[-1](feats[-1])
            for lat, feat in zip(reversed(self.lateral[:-1]), reversed(feats[:-1])):  # FPN-style top-down path
                y = nn.functional.interpolate(y, size=feat.shape[-2:], mode="bilinear", align_corners=False) + lat(feat)
            y = self.head(y)
        else:
            y = self.head(feats[-1])
        return nn.functional.interpolate(y, size=size, mode="bilinear", align_corners=False)


class SiameseIDYN(nn.Module):
    def __init__(self, backbone: str = "resnet34", pretrained: str | None = None):
        super().__init__()
        self.encoder = nn.Sequential(resnet(backbone, pretrained), nn.ReLU())  # 1,000-d, ReLU output
        self.pick = nn.Linear(2000, 2)
        self.place = nn.Linear(2002, 2)

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        both = self.encoder(torch.cat([obs, next_obs]))
        z = torch.cat(both.chunk(2), dim=1)
        pick = torch.sigmoid(self.pick(z))
        place = torch.sigmoid(self.place(torch.cat([z, pick], dim=1)))
        return pick, place


class CoverageCRL(nn.Module):
    TILE = 250

    def __init__(self, backbone: str = "resnet34", pretrained: str | None = None, action_dim: int = 4):
        super().__init__()
        self.encoder = resnet(backbone, pretrained)  # 1,000-d
        self.head = nn.Sequential(
            nn.Linear(1000 + action_dim * self.TILE, 256), nn.ReLU(), nn.Linear(256, 1), nn.Tanh()
        )

    def score(self, code: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Predicted coverage change for each (code row, action row)."""
        return self.head(torch.cat([code, actions.repeat(1, self.TILE)], dim=1)).squeeze(1)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.score(self.encoder(obs), actions)

    @torch.no_grad()
    def score_actions(self, obs: torch.Tensor, actions: torch.Tensor, batch: int = 4096) -> torch.Tensor:
        """Scores of N actions on ONE observation (1, 3, H, W): one encoder pass, batched head."""
        code = self.encoder(obs)
        out = [self.score(code.expand(len(chunk), -1), chunk) for chunk in actions.split(batch)]
        return torch.cat(out)
