"""Learned policies: a trained checkpoint wrapped as a `collect` policy (act(observation) -> Action).

`collect` never imports this module; its Hydra policy configs (`conf/policy/lp0ap1.yaml`, …) name
these classes as `_target_`, so `python -m collect lp0ap1 --ckpt PATH` and DAgger rollouts run them.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from hydra.utils import instantiate

from collect import perception
from collect.cell import Observation
from collect.policies import Action, EdgePullPolicy, Policy, RandomPolicy
from datasets.augment import center_crop_origin


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or of another model than the policy needs."""


def load_network(ckpt: str | Path, expected: tuple[str, ...]) -> tuple[torch.nn.Module, dict]:
    """The trained network of a foldcell checkpoint (checked to be one of the `expected` models) and
    its metadata: model name, network config, the input crop and the resolution it was trained at."""
    path = Path(ckpt)
    if not path.is_file():
        raise CheckpointError(f"ckpt={path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - any failure to read is the same finding
        raise CheckpointError(f"ckpt={path}: not a readable checkpoint ({err})") from err
    meta = state.get("foldcell") if isinstance(state, dict) else None
    if meta is None:
        raise CheckpointError(f"ckpt={path}: not a foldcell training checkpoint (no 'foldcell' entry)")
    if meta["model"] not in expected:
        raise CheckpointError(f"ckpt={path}: a {meta['model']!r} checkpoint; this policy needs one of {list(expected)}")
    net_cfg = dict(meta["net"])
    net_cfg["pretrained"] = None  # the checkpoint holds the trained weights
    net = instantiate(net_cfg)
    weights = {k[len("model."):]: v for k, v in state["state_dict"].items() if k.startswith("model.")}
    net.load_state_dict(weights)
    return net.eval(), meta


def model_input(rgb: np.ndarray, crop: int, resolution: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """The centre crop the datasets train on, resized to the training resolution, as (1, 3, r, r)."""
    h, w = rgb.shape[:2]
    x0, y0 = center_crop_origin(w, h, crop)
    img = rgb[y0 : y0 + crop, x0 : x0 + crop]
    if resolution != crop:
        img = cv2.resize(img, (resolution, resolution), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div(255.0).unsqueeze(0), (x0, y0)


class LP0AP1Policy(EdgePullPolicy):
    """LP0AP1: sample the pick from the FCN heatmap thresholded at 0.1 with probability proportional
    to its intensity; place by the AEP rule; the paper's recentering and recovery; stop at 96 %."""

    name = "lp0ap1"

    def __init__(self, ckpt: str, threshold: float = 0.1, **aep):
        super().__init__(**aep)
        self.ckpt = str(ckpt)
        self.threshold = float(threshold)
        self.net, self.meta = load_network(ckpt, ("pick_fcn",))

    @torch.no_grad()
    def heatmap(self, rgb: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        x, origin = model_input(rgb, self.meta["crop"], self.meta["resolution"])
        return torch.sigmoid(self.net(x))[0, 0].numpy(), origin

    def act(self, obs: Observation, privileged=None) -> Action:
        action = super().act(obs)  # recentering / recovery / the analytic place rule
        if action.primitive != "flatten":
            return action
        mask = perception.garment_mask(obs.rgb)
        heat, (x0, y0) = self.heatmap(obs.rgb)
        p = np.where(heat > self.threshold, heat, 0.0).ravel()
        if p.sum() <= 0:
            return Action("flatten", action.pick_px, action.place_px, info={"pick": "aep (empty heatmap)"})
        i = self.rng.choice(len(p), p=p / p.sum())
        scale = self.meta["crop"] / self.meta["resolution"]  # heatmap pixel -> crop pixel (centres)
        pick = np.array([x0, y0]) + (np.array([i % heat.shape[1], i // heat.shape[1]]) + 0.5) * scale - 0.5
        pick = np.clip(np.round(pick), [0, 0], [obs.camera.width - 1, obs.camera.height - 1])
        if not mask[int(pick[1]), int(pick[0])]:
            pick = perception.nearest_garment(mask, pick)  # a model pick that misses is moved onto the cloth
        cov = perception.coverage(mask)
        k = self.k_near if (self.shrink and cov >= self.shrink_at) else self.k_far
        place = np.clip(perception.edge_pull_place(mask, pick, k), [0, 0], [obs.camera.width - 1, obs.camera.height - 1])
        return Action("flatten", pick, place, info={"pick": "heatmap", "k": k})

    def config(self) -> dict:
        return {**super().config(), "name": self.name, "ckpt": self.ckpt, "threshold": self.threshold}


class CRLPolicy(Policy):
    """CRL: sample RAND-style actions, score them all with one encoder pass, run the best."""

    name = "crl"

    def __init__(self, ckpt: str, samples: int = 10_000, batch: int = 4096, workspace=None, primitives=None):
        super().__init__(workspace, primitives)
        self.ckpt, self.samples, self.batch = str(ckpt), int(samples), int(batch)
        self.net, self.meta = load_network(ckpt, ("crl",))
        self.sampler = RandomPolicy(workspace=self.workspace)

    def candidates(self, obs: Observation) -> np.ndarray:
        self.sampler.rng = self.rng
        acts = [self.sampler.act(obs) for _ in range(self.samples)]
        return np.array([[*a.pick_px, *a.place_px] for a in acts if a.pick_px is not None], dtype=np.float64)

    @torch.no_grad()
    def act(self, obs: Observation, privileged=None) -> Action:
        cands = self.candidates(obs)
        if len(cands) == 0:
            return Action("drop", info={"reason": "no garment in view"})
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, (x0, y0) = model_input(obs.rgb, crop, res)
        # The datasets' normalisation: crop pixel q (centres at integers) -> (q * res / crop + 0.5) / res.
        norm = np.clip(((cands - [x0, y0, x0, y0]) * res / crop + 0.5) / res, 0.0, 1.0)
        scores = self.net.score_actions(x, torch.from_numpy(norm).float(), self.batch).numpy()
        best = int(scores.argmax())
        return Action("flatten", cands[best, :2], cands[best, 2:], info={"predicted_gain": float(scores[best])})
