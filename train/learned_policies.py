"""Learned policies: a trained checkpoint wrapped as a `collect` policy (act(observation) -> Action).

`collect` never imports this module; its Hydra policy configs (`conf/policy/lp0ap1.yaml`, …) name
these classes as `_target_`, so `python -m collect lp0ap1 --ckpt PATH` and DAgger rollouts run them.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from collect.cell import Observation, perception
from collect.cell.config import ConfigError, param, parse
from collect.cell.template import FlatTemplate
from collect.policies import Action, FlatteningPolicy, Policy, SupervisionParams
from collect.policies.baselines import (
    EdgePullParams,
    edge_pull,
    edge_pull_place,
    sample_rand_actions,
)
from collect.policies.folding import FOLD_STEPS, ASMParams, ASMPolicy, FoldDemonstration
from datasets.augment import center_crop_origin, transform_points, warp_image
from datasets.torch_data import (
    HEATMAP_SIGMA_PX,
    KEYPOINT_CAPS,
    com_crop_origin,
    points_to_unit,
    unit_to_points,
    view_matrix,
)
from train.checkpoints import CheckpointError, load_trained_network  # noqa: F401 - CheckpointError is re-exported here


def load_network(ckpt: str | Path, expected: tuple[str, ...]) -> tuple[torch.nn.Module, dict]:
    """The trained network of a foldcell checkpoint (checked to be one of the `expected` models) and
    its metadata: model name, network config, the input crop and the resolution it was trained at.
    Read safely by `train.checkpoints`: a file that holds code, or names what to build, is refused."""
    return load_trained_network(ckpt, expected)


def model_input(
    rgb: np.ndarray, origin: tuple[int, int], crop: int, resolution: int
) -> tuple[torch.Tensor, np.ndarray]:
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


# The paper's text: "if the pick point misses the fabric, it is analytically corrected to the
# nearest point on the fabric mask" (its code moves every model pick 15 px further in).
MISSED_PICK_INSET_PX = 0.0


def onto_garment(mask: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A model's pick `p`, corrected onto the garment as the paper's text says."""
    return perception.into_garment(mask, p, MISSED_PICK_INSET_PX)


def inset_from_edge(mask: np.ndarray, p, inset_px: float) -> np.ndarray:
    """A pick as the paper's code corrects it (analytic_benchmark.closest_blue_pixel_to_point with
    momentum=15, called by bc_smoothing.get_model_prediction): the nearest garment pixel (`p` itself
    when on the garment), moved `inset_px` further from that pixel's nearest background pixel. Its
    search runs on a 4 px grid, so it moves nearly every pick, on the cloth or not, inside the
    outline. Kept at the garment pixel where the moved point would leave the garment (a thin sleeve)."""
    p = np.asarray(p, np.float64)
    if not mask.any():
        return p
    g = perception.nearest_garment(mask, p)
    away = g - perception.nearest_background(mask, g)
    inside = np.round(g + inset_px * away / max(float(np.linalg.norm(away)), 1e-9))
    u, v = int(inside[0]), int(inside[1])
    return inside if 0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and mask[v, u] else g


def picks_on_garment(obs: Observation, m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w): whether each heatmap pixel's pick (its image pixel) lies on the garment mask: the
    paper's code multiplies its heatmap by the crop's shirt mask."""
    vs, us = np.mgrid[: shape[0], : shape[1]]
    px = on_image(obs, to_image(m, np.stack([us.ravel(), vs.ravel()], axis=1))).astype(np.int64)
    return obs.mask[px[:, 1], px[:, 0]].reshape(shape)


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


PICK_RULES = ("sample", "paper_code")


@dataclass(frozen=True, kw_only=True)
class LP0AP1Params(EdgePullParams):
    ckpt: str
    threshold: float = param(0.1, 0.0, 1.0, doc="heatmap values above this are pick candidates")
    pick_rule: str = param(
        "sample",
        doc="sample: the paper's text (the whole heatmap; an AEP pull when none passes); "
        "paper_code: its code (the heatmap on the garment; its argmax when none passes; inset_px)",
    )
    inset_px: float = param(
        15.0, 0.0, 200.0, doc="paper_code: each pick moved this far further from the garment's edge (its code's 15)"
    )

    def __post_init__(self):
        if self.pick_rule not in PICK_RULES:
            raise ConfigError(f"policy.pick_rule={self.pick_rule!r}: expected one of {list(PICK_RULES)}")


class LP0AP1Policy(FlatteningPolicy):
    """LP0AP1: sample the pick from the FCN heatmap thresholded at 0.1 with probability proportional
    to its intensity; place by the AEP rule; the paper's recentering and recovery; stop at 96 %.

    `pick_rule=sample` (the default, the paper's text): the whole heatmap; an empty one falls back
    to AEP's pull; a pick off the cloth is moved onto it (`onto_garment`). `pick_rule=paper_code`
    (bc_smoothing.get_model_prediction and get_some_point of the paper's code): only the heatmap on
    the garment; when nothing there passes the threshold, its argmax; the place computed from that
    pick, and then the pick moved `inset_px` inside the outline (`inset_from_edge`), in that order
    as its code does. The action's info names the rule and whether its fallback chose the pick."""

    name = "lp0ap1"
    Params = LP0AP1Params

    def __init__(self, params=None, **kwargs):
        super().__init__(params, **kwargs)
        self.net, self.meta = load_network(self.params.ckpt, ("pick_fcn",))

    @torch.no_grad()
    def heatmap(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pick heatmap and the view matrix (image pixel -> heatmap pixel)."""
        x, m = model_input(rgb, centre_origin(rgb, self.meta["crop"]), self.meta["crop"], self.meta["resolution"])
        return torch.sigmoid(self.net(x))[0, 0].numpy(), m

    def pull(self, obs: Observation) -> Action:
        heat, m = self.heatmap(obs.rgb)
        if self.params.pick_rule == "paper_code":
            return self._paper_code_pull(obs, heat, m)
        rule = {"pick_rule": "sample"}
        p = np.where(heat > self.params.threshold, heat, 0.0).ravel()
        if p.sum() <= 0:
            a = edge_pull(obs, self.params, self.rng)
            return Action(
                "flatten",
                a.pick_px,
                a.place_px,
                info={"pick": "aep (empty heatmap)", **rule, "fallback": True, **a.info},
            )
        i = int(self.rng.choice(len(p), p=p / p.sum()))
        hu, hv = i % heat.shape[1], i // heat.shape[1]
        pick = onto_garment(obs.mask, on_image(obs, to_image(m, [[hu, hv]])[0]))
        place, k = edge_pull_place(obs, pick, self.params)
        return Action(
            "flatten",
            pick,
            on_image(obs, place),
            info={"pick": "heatmap", **rule, "fallback": False, "heatmap_px": [hu, hv], "k": k},
        )

    def _paper_code_pull(self, obs: Observation, heat: np.ndarray, m: np.ndarray) -> Action:
        on_garment = picks_on_garment(obs, m, heat.shape)
        masked = np.where(on_garment, heat, 0.0)
        p = np.where(masked > self.params.threshold, masked, 0.0).ravel()
        fallback = bool(p.sum() <= 0)
        if fallback:  # its code's get_some_point(max_point=True); with no garment in the crop, the raw heatmap's
            i = int(np.argmax(masked if on_garment.any() else heat))
        else:
            i = int(self.rng.choice(len(p), p=p / p.sum()))
        hu, hv = i % heat.shape[1], i // heat.shape[1]
        aimed = on_image(obs, to_image(m, [[hu, hv]])[0])
        place, k = edge_pull_place(obs, aimed, self.params)  # its code places from the pick before correcting it
        pick = inset_from_edge(obs.mask, aimed, self.params.inset_px)
        info = {
            "pick": "argmax (nothing above the threshold)" if fallback else "heatmap",
            "pick_rule": "paper_code",
            "fallback": fallback,
            "heatmap_px": [hu, hv],
            "aimed_px": aimed.tolist(),
            "k": k,
        }
        return Action("flatten", pick, on_image(obs, place), info=info)


@dataclass(frozen=True, kw_only=True)
class CRLParams(SupervisionParams):
    ckpt: str
    samples: int = param(10_000, 1, 10_000_000, doc="RAND-style candidate actions scored per decision")
    batch: int = param(4096, 1, 1_000_000, doc="candidates per head pass")
    max_fraction: float = param(0.5, 0.0, 1.0, lo_open=True, doc="RAND's place range (fraction of the workspace)")


class CRLPolicy(FlatteningPolicy):
    """CRL: sample RAND-style actions (vectorised, one mask), score them all with one encoder pass
    and a batched head, run the best. Recentering and recovery as the other flattening policies
    (the paper's code runs them before CRL's sampling too)."""

    name = "crl"
    Params = CRLParams

    def __init__(self, params=None, **kwargs):
        super().__init__(params, **kwargs)
        self.net, self.meta = load_network(self.params.ckpt, ("crl",))

    def candidates(self, obs: Observation) -> np.ndarray:
        """(n, 4) pick u, v, place u, v in image pixels: RAND's distribution."""
        return sample_rand_actions(obs, self.workspace, self.params.max_fraction, self.rng, self.params.samples)

    @torch.no_grad()
    def scores(self, obs: Observation, cands: np.ndarray) -> np.ndarray:
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(obs.rgb, centre_origin(obs.rgb, crop), crop, res)
        q, _ = transform_points(m, cands.reshape(-1, 2), (res, res))
        norm = points_to_unit(q, res).reshape(-1, 4)  # the datasets' action normalisation
        return self.net.score_actions(x, torch.from_numpy(norm).float(), self.params.batch).numpy()

    def pull(self, obs: Observation) -> Action:
        cands = self.candidates(obs)
        if len(cands) == 0:
            return Action("drop", info={"reason": "no garment in view"})
        scores = self.scores(obs, cands)
        best = int(scores.argmax())
        return Action("flatten", cands[best, :2], cands[best, 2:], info={"predicted_gain": float(scores[best])})


def fit_template_rotation(
    obs_pts: np.ndarray, obs_cls: np.ndarray, tmpl_pts: np.ndarray, tmpl_cls: np.ndarray, obs_com, tmpl_com
):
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
        theta = float(
            np.arctan2(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0]), np.sum(b[:, 0] * a[:, 0] + b[:, 1] * a[:, 1]))
        )
        rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        target = b @ rot.T + np.asarray(obs_com, np.float64)
        cost = float(np.sum((obs_pts - target) ** 2))
        if cost < best_cost:
            best_cost, best = cost, (target, theta, cost)
    if not np.isfinite(best_cost):  # more observed points of a class than the template has
        raise ValueError(f"keypoint classes {list(obs_cls)}: more points of a class than the template holds")
    return best


@dataclass(frozen=True, kw_only=True)
class KPParams(EdgePullParams):
    ckpt: str
    template: str | None = None  # a recorded FlatTemplate .npz; None: the simulated cell's own
    threshold: float = param(0.2, 0.0, 1.0, doc="heatmap maxima at or above this are keypoints")
    min_error_px: float = param(10.0, 0.0, 1000.0, doc="keypoints closer than this to their places count as placed")


class KPPolicy(FlatteningPolicy):
    """KP: keypoints from the 3 thresholded heatmaps (>= 0.2; at most 1 collar, 2 sleeves, 2 base
    corners), the flat template rotated about the shirt's centre of mass to fit them, and a pull of
    the keypoint with the largest error to its place on the template. Recentering and recovery as
    the other flattening policies; an AEP pull when no keypoint is seen or all are within
    `min_error_px` of their places (the paper's failure mode of keypoints hidden under the cloth)."""

    name = "kp"
    Params = KPParams

    def __init__(self, params=None, *, template: FlatTemplate, **kwargs):
        super().__init__(params, **kwargs)
        self.template = template
        self.net, self.meta = load_network(self.params.ckpt, ("kp_fcn",))

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> KPPolicy:
        p = parse(KPParams, params, "policy")
        return cls(
            p, template=FlatTemplate.for_cell(cell, p.template), workspace=cell.workspace_bounds, primitives=primitives
        )

    @torch.no_grad()
    def keypoints(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detected keypoints: image pixels (N, 2) and their classes (N,)."""
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(rgb, centre_origin(rgb, crop), crop, res)
        heat = torch.sigmoid(self.net(x))[0].numpy()
        min_distance = 2 * HEATMAP_SIGMA_PX * res / crop  # two labels closer than this are one blob
        pts, cls = [], []
        for c, cap in enumerate(KEYPOINT_CAPS):
            q = heatmap_points(heat[c], self.params.threshold, cap, min_distance)
            pts.extend(to_image(m, q) if len(q) else [])
            cls.extend([c] * len(q))
        return np.array(pts, np.float64).reshape(-1, 2), np.array(cls, np.int64)

    def pull(self, obs: Observation) -> Action:
        pts, cls = self.keypoints(obs.rgb)
        if len(pts) == 0:
            return self._fallback(obs, "aep (no keypoint seen)")
        t = self.template
        targets, theta, _ = fit_template_rotation(
            pts, cls, t.keypoints_px, t.keypoint_classes, perception.center_of_mass(obs.mask), t.com
        )
        err = np.linalg.norm(pts - targets, axis=1)
        j = int(err.argmax())
        if err[j] < self.params.min_error_px:
            return self._fallback(obs, "aep (keypoints in place)")
        pick = onto_garment(obs.mask, on_image(obs, pts[j]))
        info = {
            "pick": "keypoint",
            "class": int(cls[j]),
            "error_px": float(err[j]),
            "theta": theta,
            "keypoints": pts.tolist(),
        }
        return Action("flatten", pick, on_image(obs, targets[j]), info=info)

    def _fallback(self, obs: Observation, why: str) -> Action:
        a = edge_pull(obs, self.params, self.rng)
        return Action("flatten", a.pick_px, a.place_px, info={"pick": why, **a.info})


@dataclass(frozen=True, kw_only=True)
class IDYNParams(SupervisionParams):
    ckpt: str
    template: str | None = None  # a recorded FlatTemplate .npz; None: the simulated cell's own


class IDYNPolicy(FlatteningPolicy):
    """IDYN: the inverse dynamics model on (o_t, the flat template image) gives the action; a pick
    that misses the garment is moved to the nearest garment pixel. Recentering and recovery as the
    other flattening policies."""

    name = "idyn"
    Params = IDYNParams

    def __init__(self, params=None, *, template: FlatTemplate, **kwargs):
        super().__init__(params, **kwargs)
        self.template = template
        self.net, self.meta = load_network(self.params.ckpt, ("idyn",))
        crop, res = self.meta["crop"], self.meta["resolution"]
        self.goal, _ = model_input(template.rgb, centre_origin(template.rgb, crop), crop, res)

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> IDYNPolicy:
        p = parse(IDYNParams, params, "policy")
        return cls(
            p, template=FlatTemplate.for_cell(cell, p.template), workspace=cell.workspace_bounds, primitives=primitives
        )

    @torch.no_grad()
    def predict(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's (pick, place) in image pixels for o_t = rgb and o_t+1 = the template."""
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(rgb, centre_origin(rgb, crop), crop, res)
        pick, place = self.net(x, self.goal)
        q = unit_to_points(torch.cat([pick, place], 1).numpy().reshape(2, 2), res)
        p = to_image(m, q)
        return p[0], p[1]

    def pull(self, obs: Observation) -> Action:
        pick, place = self.predict(obs.rgb)
        info = {"pick": "model", "model_pick": pick.tolist()}
        return Action("flatten", onto_garment(obs.mask, on_image(obs, pick)), on_image(obs, place), info=info)


@dataclass(frozen=True, kw_only=True)
class LP0LP1Params:
    ckpt: str
    actions: int = param(
        len(FOLD_STEPS), 1, 100, doc="folds per episode (the sim's fold demonstrator makes 3; the paper's people 4)"
    )


class LP0LP1Policy(Policy):
    """LP0LP1 (folding): the 2-channel heatmaps of the crop at the garment's centre of mass give the
    fold pick (channel 0's maximum) and place (channel 1's); `actions` fold pick-and-places from
    the flat shirt (as many as the demonstrations have), then done."""

    name = "lp0lp1"
    Params = LP0LP1Params
    task = "fold"
    start = "flat"

    def __init__(self, params=None, **kwargs):
        super().__init__(params, **kwargs)
        self.net, self.meta = load_network(self.params.ckpt, ("fold_fcn",))
        self.taken = 0

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.taken = 0

    def done(self, obs: Observation) -> bool:
        return self.taken >= self.params.actions

    @torch.no_grad()
    def predict(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        crop, res = self.meta["crop"], self.meta["resolution"]
        x, m = model_input(obs.rgb, com_crop_origin(obs.mask, crop), crop, res)
        heat = torch.sigmoid(self.net(x))[0].numpy()
        q = [np.unravel_index(int(h.argmax()), h.shape)[::-1] for h in heat[:2]]
        p = to_image(m, np.array(q, np.float64))
        return p[0], p[1]

    def act(self, obs: Observation, privileged=None) -> Action:
        pick, place = self.predict(obs)
        self.taken += 1
        return Action(
            "fold",
            onto_garment(obs.mask, on_image(obs, pick)),
            on_image(obs, place),
            info={"fold_step": self.taken, "model_pick": pick.tolist()},
        )


@dataclass(frozen=True, kw_only=True)
class DropParams(LP0AP1Params):
    drop_below: float = param(
        0.45, 0.0, 1.0, doc="coverage below which to drop (evaluate drop-fit's threshold; the paper's 45 %)"
    )


class DropLP0AP1Policy(LP0AP1Policy):
    """DROP: the policy Q-iteration returns in the paper's form — a centre-of-mass drop while the
    coverage is below `drop_below`, LP0AP1 above it."""

    name = "drop"
    Params = DropParams

    def act(self, obs: Observation, privileged=None) -> Action:
        if obs.mask.any() and obs.coverage < self.params.drop_below:
            return Action("drop", info={"reason": f"coverage below {self.params.drop_below:.0%}"})
        return super().act(obs)


@dataclass(frozen=True, kw_only=True)
class AASMParams(LP0AP1Params):
    demo: str | None = None  # a recorded FoldDemonstration .npz; None: the simulated cell records its own
    step_deg: float = param(1.0, 0.01, 90.0, doc="rotation sweep step of ASM's shape match")
    flatten_actions: int = param(
        100, 0, 100_000, doc="flattening actions after which ASM folds even short of C (the paper's flattening budget)"
    )


class AASMPolicy(Policy):
    """A-ASM: LP0AP1 flattens the crumpled shirt until the coverage reaches the threshold C, or for
    at most `flatten_actions` actions, then ASM folds it, in one episode (done after ASM's folds).
    Without the budget a flattener that never reaches C would never fold, and the fold row would
    score a half-spread shirt."""

    name = "a_asm"
    Params = AASMParams
    task = "fold"  # from the crumple: flattening is its first phase

    def __init__(self, params=None, *, demo: FoldDemonstration, **kwargs):
        super().__init__(params, **kwargs)
        p = self.params
        flat_fields = {f.name for f in dataclasses.fields(LP0AP1Params)}
        self.flattener = LP0AP1Policy(
            LP0AP1Params(**{k: getattr(p, k) for k in flat_fields}),
            workspace=self.workspace,
            primitives=self.primitives,
        )
        self.folder = ASMPolicy(
            ASMParams(demo=p.demo, step_deg=p.step_deg), demo=demo, workspace=self.workspace, primitives=self.primitives
        )
        self.folding = False
        self.flattened = 0  # flattening actions so far this episode

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> AASMPolicy:
        p = parse(AASMParams, params, "policy")
        return cls(
            p,
            demo=FoldDemonstration.for_cell(cell, p.demo, primitives),
            workspace=cell.workspace_bounds,
            primitives=primitives,
        )

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.flattener.reset(rng)
        self.folder.reset(rng)
        self.folding = False
        self.flattened = 0

    def done(self, obs: Observation) -> bool:
        return self.folder.done(obs)

    def act(self, obs: Observation, privileged=None) -> Action:
        self.folding = self.folding or obs.flat or self.flattened >= self.params.flatten_actions
        a = (self.folder if self.folding else self.flattener).act(obs)
        a.info["phase"] = "fold" if self.folding else "flatten"
        self.flattened += not self.folding
        return a
