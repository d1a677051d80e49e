"""Learned policies: a trained checkpoint wrapped as a `collect` policy (act(observation) -> Action).

`collect` never imports this module; its Hydra policy configs (`conf/policy/lp0ap1.yaml`, …) name
these classes as `_target_`, so `python -m collect lp0ap1 --ckpt PATH` and DAgger rollouts run them.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import torch
from hydra.utils import instantiate

from collect import perception
from collect.cell import Observation
from collect.policies import Action, EdgePullPolicy, Policy, RandomPolicy
from collect.template import FlatTemplate
from datasets.augment import center_crop_origin, transform_points, warp_image
from datasets.torch_data import HEATMAP_SIGMA_PX, KEYPOINT_CAPS, com_crop_origin, points_to_unit, unit_to_points, view_matrix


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


def model_input(rgb: np.ndarray, origin: tuple[int, int], crop: int, resolution: int) -> tuple[torch.Tensor, np.ndarray]:
    """The crop at `origin` as the datasets make it (the same matrix and warp), as (1, 3, r, r), and
    that matrix (image pixel -> model pixel)."""
    m = view_matrix(origin, crop, resolution)
    img = warp_image(rgb, m, (resolution, resolution))
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div(255.0).unsqueeze(0), m


def centre_origin(rgb: np.ndarray, crop: int) -> tuple[int, int]:
    return center_crop_origin(rgb.shape[1], rgb.shape[0], crop)


def to_image(m: np.ndarray, q) -> np.ndarray:
    """Model pixels (N, 2) -> image pixels, through the inverse of the view matrix `m`."""
    return transform_points(np.linalg.inv(m), q, (1, 1))[0]


def on_image(obs: Observation, p) -> np.ndarray:
    """A point rounded and clipped to the observation's pixels."""
    return np.clip(np.round(np.asarray(p, np.float64)), [0, 0], [obs.camera.width - 1, obs.camera.height - 1])


def onto_garment(mask: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The paper: "if the pick point misses the fabric, it is analytically corrected to the nearest
    point on the fabric mask"."""
    return p if mask[int(p[1]), int(p[0])] or not mask.any() else perception.nearest_garment(mask, p)


def heatmap_points(heat: np.ndarray, threshold: float, k: int, min_distance: float) -> np.ndarray:
    """Up to `k` local maxima (u, v) of `heat` at or above `threshold`, strongest first, at least
    `min_distance` model pixels apart (the paper's thresholded heatmaps -> at most k points)."""
    r = max(1, int(round(min_distance)))
    peaks = (heat >= threshold) & (heat >= cv2.dilate(heat, np.ones((2 * r + 1, 2 * r + 1), np.uint8)))
    vs, us = np.nonzero(peaks)
    order = np.argsort(-heat[vs, us], kind="stable")
    kept: list[tuple[float, float]] = []
    for i in order:
        p = (float(us[i]), float(vs[i]))
        if all((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 >= min_distance**2 for q in kept):
            kept.append(p)
            if len(kept) == k:
                break
    return np.array(kept, np.float64).reshape(-1, 2)


class LearnedFlattening(EdgePullPolicy):
    """A flattening policy whose pull comes from a model: the paper's recentering and random
    recovery, and AEP's pull as the fallback, come from `EdgePullPolicy`; a subclass's
    `model_action(obs, mask, fallback)` replaces the pull."""

    def act(self, obs: Observation, privileged=None) -> Action:
        action = super().act(obs)  # recentering / recovery / the analytic pull
        if action.primitive != "flatten":
            return action
        return self.model_action(obs, perception.garment_mask(obs.rgb), action)

    def model_action(self, obs: Observation, mask: np.ndarray, fallback: Action) -> Action:
        raise NotImplementedError


class LP0AP1Policy(LearnedFlattening):
    """LP0AP1: sample the pick from the FCN heatmap thresholded at 0.1 with probability proportional
    to its intensity; place by the AEP rule; the paper's recentering and recovery; stop at 96 %."""

    name = "lp0ap1"

    def __init__(self, ckpt: str, threshold: float = 0.1, **aep):
        super().__init__(**aep)
        self.ckpt = str(ckpt)
        self.threshold = float(threshold)
        self.net, self.meta = load_network(ckpt, ("pick_fcn",))

    @torch.no_grad()
    def heatmap(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pick heatmap and the view matrix (image pixel -> heatmap pixel)."""
        x, m = model_input(rgb, centre_origin(rgb, self.meta["crop"]), self.meta["crop"], self.meta["resolution"])
        return torch.sigmoid(self.net(x))[0, 0].numpy(), m

    def model_action(self, obs: Observation, mask: np.ndarray, fallback: Action) -> Action:
        heat, m = self.heatmap(obs.rgb)
        p = np.where(heat > self.threshold, heat, 0.0).ravel()
        if p.sum() <= 0:
            return Action("flatten", fallback.pick_px, fallback.place_px, info={"pick": "aep (empty heatmap)"})
        i = self.rng.choice(len(p), p=p / p.sum())
        pick = onto_garment(mask, on_image(obs, to_image(m, [[i % heat.shape[1], i // heat.shape[1]]])[0]))
        cov = perception.coverage(mask)
        k = self.k_near if (self.shrink and cov >= self.shrink_at) else self.k_far
        place = on_image(obs, perception.edge_pull_place(mask, pick, k))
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
        x, m = model_input(obs.rgb, centre_origin(obs.rgb, crop), crop, res)
        q, _ = transform_points(m, cands.reshape(-1, 2), (res, res))
        norm = points_to_unit(q, res).reshape(-1, 4)  # the datasets' action normalisation
        scores = self.net.score_actions(x, torch.from_numpy(norm).float(), self.batch).numpy()
        best = int(scores.argmax())
        return Action("flatten", cands[best, :2], cands[best, 2:], info={"predicted_gain": float(scores[best])})


def fit_template_rotation(obs_pts: np.ndarray, obs_cls: np.ndarray, tmpl_pts: np.ndarray, tmpl_cls: np.ndarray, obs_com, tmpl_com):
    """KP's template match: the rotation theta (about the observed centre of mass, the template's
    centre of mass placed on it) minimising sum |p_obs - R_theta p_template|^2 over the visible
    keypoints, each matched to a template keypoint of its own class (both sleeves and both base
    corners are tried either way round). Returns (targets (N, 2) on the image for the observed
    points, theta, cost); with no observed point, (empty, 0, 0)."""
    obs_pts = np.asarray(obs_pts, np.float64).reshape(-1, 2)
    a = obs_pts - np.asarray(obs_com, np.float64)
    b_all = np.asarray(tmpl_pts, np.float64) - np.asarray(tmpl_com, np.float64)
    best = (np.zeros((0, 2)), 0.0, 0.0)
    if len(a) == 0:
        return best
    choices = []  # per observed point, the template points of its class
    for c in obs_cls:
        opts = np.flatnonzero(tmpl_cls == c)
        if len(opts) == 0:
            raise ValueError(f"keypoint class {c}: the template has no keypoint of it")
        choices.append(opts)
    best_cost = np.inf
    for assign in itertools.product(*choices):
        if len(set(assign)) < len(assign):  # two observed points on one template point
            continue
        b = b_all[list(assign)]
        # argmin_theta sum |a - R b|^2 = atan2(sum b x a, sum b . a)
        theta = float(np.arctan2(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]), np.sum(b[:, 0] * a[:, 0] + b[:, 1] * a[:, 1])))
        rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        target = b @ rot.T + np.asarray(obs_com, np.float64)
        cost = float(np.sum((obs_pts - target) ** 2))
        if cost < best_cost:
            best_cost, best = cost, (target, theta, cost)
    if not np.isfinite(best_cost):  # more observed points of a class than the template has
        raise ValueError(f"keypoint classes {list(obs_cls)}: more points of a class than the template holds")
    return best


class KPPolicy(LearnedFlattening):
    """KP: keypoints from the 3 thresholded heatmaps (>= 0.2; at most 1 collar, 2 sleeves, 2 base
    corners), the flat template rotated about the shirt's centre of mass to fit them, and a pull of
    the keypoint with the largest error to its place on the template. Recentering and recovery as
    the other flattening policies; an AEP pull when no keypoint is seen or all are within
    `min_error_px` of their places (the paper's failure mode of keypoints hidden under the cloth)."""

    name = "kp"

    def __init__(self, ckpt: str, template: FlatTemplate, threshold: float = 0.2, min_error_px: float = 10.0, **aep):
        super().__init__(**aep)
        self.ckpt, self.threshold, self.min_error_px = str(ckpt), float(threshold), float(min_error_px)
        self.template = template
        self.net, self.meta = load_network(ckpt, ("kp_fcn",))

    @classmethod
    def for_cell(cls, cell, template: str | None = None, **kwargs) -> "KPPolicy":
        tmpl = FlatTemplate.for_cell(cell, template)
        return cls(template=tmpl, workspace=cell.workspace_bounds.tolist(), **kwargs)

    @torch.no_grad()
    def keypoints(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detected keypoints: image pixels (N, 2) and their classes (N,)."""
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(rgb, centre_origin(rgb, crop), crop, res)
        heat = torch.sigmoid(self.net(x))[0].numpy()
        min_distance = 2 * HEATMAP_SIGMA_PX * res / crop  # two labels closer than this are one blob
        pts, cls = [], []
        for c, cap in enumerate(KEYPOINT_CAPS):
            q = heatmap_points(heat[c], self.threshold, cap, min_distance)
            pts.extend(to_image(m, q) if len(q) else [])
            cls.extend([c] * len(q))
        return np.array(pts, np.float64).reshape(-1, 2), np.array(cls, np.int64)

    def model_action(self, obs: Observation, mask: np.ndarray, fallback: Action) -> Action:
        pts, cls = self.keypoints(obs.rgb)
        if len(pts) == 0:
            return Action("flatten", fallback.pick_px, fallback.place_px, info={"pick": "aep (no keypoint seen)"})
        t = self.template
        targets, theta, _ = fit_template_rotation(pts, cls, t.keypoints_px, t.keypoint_classes, perception.center_of_mass(mask), t.com)
        err = np.linalg.norm(pts - targets, axis=1)
        j = int(err.argmax())
        if err[j] < self.min_error_px:
            return Action("flatten", fallback.pick_px, fallback.place_px, info={"pick": "aep (keypoints in place)"})
        pick = onto_garment(mask, on_image(obs, pts[j]))
        info = {"pick": "keypoint", "class": int(cls[j]), "error_px": float(err[j]), "theta": theta, "keypoints": pts.tolist()}
        return Action("flatten", pick, on_image(obs, targets[j]), info=info)

    def config(self) -> dict:
        return {**super().config(), "name": self.name, "ckpt": self.ckpt, "threshold": self.threshold, "min_error_px": self.min_error_px}


class IDYNPolicy(LearnedFlattening):
    """IDYN: the inverse dynamics model on (o_t, the flat template image) gives the action; a pick
    that misses the garment is moved to the nearest garment pixel. Recentering and recovery as the
    other flattening policies."""

    name = "idyn"

    def __init__(self, ckpt: str, template: FlatTemplate, **aep):
        super().__init__(**aep)
        self.ckpt, self.template = str(ckpt), template
        self.net, self.meta = load_network(ckpt, ("idyn",))
        crop, res = self.meta["crop"], self.meta["resolution"]
        self.goal, _ = model_input(template.rgb, centre_origin(template.rgb, crop), crop, res)

    @classmethod
    def for_cell(cls, cell, template: str | None = None, **kwargs) -> "IDYNPolicy":
        return cls(template=FlatTemplate.for_cell(cell, template), workspace=cell.workspace_bounds.tolist(), **kwargs)

    @torch.no_grad()
    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's (pick, place) in image pixels for o_t = rgb and o_t+1 = the template."""
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(rgb, centre_origin(rgb, crop), crop, res)
        pick, place = self.net(x, self.goal)
        q = unit_to_points(torch.cat([pick, place], 1).numpy().reshape(2, 2), res)
        p = to_image(m, q)
        return p[0], p[1]

    def model_action(self, obs: Observation, mask: np.ndarray, fallback: Action) -> Action:
        pick, place = self.predict(obs.rgb)
        info = {"pick": "model", "model_pick": pick.tolist()}
        return Action("flatten", onto_garment(mask, on_image(obs, pick)), on_image(obs, place), info=info)

    def config(self) -> dict:
        return {**super().config(), "name": self.name, "ckpt": self.ckpt}


class LP0LP1Policy(Policy):
    """LP0LP1 (folding): the 2-channel heatmaps of the crop at the garment's centre of mass give the
    fold pick (channel 0's maximum) and place (channel 1's); `actions` (4) fold pick-and-places from
    the flat shirt, then done."""

    name = "lp0lp1"
    start = "flat"

    def __init__(self, ckpt: str, actions: int = 4, workspace=None, primitives=None):
        super().__init__(workspace, primitives)
        if int(actions) < 1:
            raise ValueError(f"lp0lp1.actions={actions!r}: expected an integer >= 1")
        self.ckpt, self.actions = str(ckpt), int(actions)
        self.net, self.meta = load_network(ckpt, ("fold_fcn",))
        self.taken = 0

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.taken = 0

    def done(self, obs: Observation) -> bool:
        return self.taken >= self.actions

    @torch.no_grad()
    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(rgb, com_crop_origin(rgb, crop), crop, res)
        heat = torch.sigmoid(self.net(x))[0].numpy()
        q = [np.unravel_index(int(h.argmax()), h.shape)[::-1] for h in heat[:2]]
        p = to_image(m, np.array(q, np.float64))
        return p[0], p[1]

    def act(self, obs: Observation, privileged=None) -> Action:
        pick, place = self.predict(obs.rgb)
        self.taken += 1
        mask = perception.garment_mask(obs.rgb)
        return Action("fold", onto_garment(mask, on_image(obs, pick)), on_image(obs, place), info={"fold_step": self.taken, "model_pick": pick.tolist()})

    def config(self) -> dict:
        return {"name": self.name, "ckpt": self.ckpt, "actions": self.actions}
