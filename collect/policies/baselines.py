"""The baseline policies of the paper: RAND, AEP (the analytic edge pull) and the centre-of-mass drop."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collect.cell import Observation, perception
from collect.cell.config import param
from collect.policies import (
    Action,
    FlatteningPolicy,
    Policy,
    SupervisionParams,
    workspace_pixels,
)


def sample_rand_actions(
    obs: Observation, workspace: np.ndarray, max_fraction: float, rng: np.random.Generator, n: int
) -> np.ndarray:
    """RAND's distribution, `n` draws at once: (n, 4) pick u, v (uniform on the garment mask) and
    place u, v (uniform on the workspace pixels within `max_fraction` of its size of the pick in x
    and y: the same distribution as the paper's resampling, without a loop that never ends for a
    pick far off the mat). (0, 4) when no garment is seen."""
    vs, us = np.nonzero(obs.mask)
    if len(us) == 0:
        return np.zeros((0, 4))
    i = rng.integers(len(us), size=n)
    p0 = np.stack([us[i], vs[i]], axis=1).astype(np.float64)
    lo, hi = workspace_pixels(obs, workspace)
    limit = max_fraction * (hi - lo)
    centre = np.clip(p0, lo, hi)
    box_lo, box_hi = np.maximum(lo, centre - limit), np.minimum(hi, centre + limit)
    p1 = np.floor(rng.uniform(box_lo, box_hi + 1)).clip(box_lo, box_hi)
    return np.concatenate([p0, p1], axis=1)


@dataclass(frozen=True)
class RandParams:
    max_fraction: float = param(
        0.5, 0.0, 1.0, lo_open=True, doc="place within this fraction of the workspace of the pick"
    )


class RandomPolicy(Policy):
    """RAND: pick uniform on the garment mask; place uniform in the workspace, within
    `max_fraction` of the workspace of the pick in x and y (paper appendix)."""

    name = "rand"
    Params = RandParams

    def act(self, obs: Observation, privileged=None) -> Action:
        a = sample_rand_actions(obs, self.workspace, self.params.max_fraction, self.rng, 1)
        if len(a) == 0:
            return Action("drop", info={"reason": "no garment in view"})
        return Action("flatten", a[0, :2], a[0, 2:])


@dataclass(frozen=True, kw_only=True)
class EdgePullParams(SupervisionParams):
    k_far: float = param(23.0, 0.0, 1000.0, doc="place gain (px) below shrink_at coverage")
    k_near: float = param(14.0, 0.0, 1000.0, doc="place gain (px) at or above shrink_at")
    shrink_at: float = param(0.75, 0.0, 2.0)
    shrink: bool = True
    edge_band_px: int = param(perception.EDGE_BAND_PX, 1, 200, doc="pick band: this far inside the garment's edge")


def edge_pull_gain(params: EdgePullParams, coverage: float) -> float:
    return params.k_near if (params.shrink and coverage >= params.shrink_at) else params.k_far


def edge_pull_place(obs: Observation, pick, params: EdgePullParams) -> tuple[np.ndarray, float]:
    """AEP's place for `pick` (clipped to the image) and the gain it used."""
    k = edge_pull_gain(params, obs.coverage)
    p1 = perception.edge_pull_place(obs.mask, pick, k)
    return np.clip(p1, [0, 0], [obs.camera.width - 1, obs.camera.height - 1]), k


def edge_pull(obs: Observation, params: EdgePullParams, rng: np.random.Generator) -> Action:
    """AEP's pull: pick uniform in the edge band (the whole mask if the band is empty), the
    analytic place."""
    band = perception.edge_band(obs.mask, params.edge_band_px)
    p0 = perception.sample_pixel(band if band.any() else obs.mask, rng)
    p1, k = edge_pull_place(obs, p0, params)
    return Action("flatten", p0, p1, info={"k": k})


class EdgePullPolicy(FlatteningPolicy):
    """AEP: pick uniform in the 40 px edge band, place by the analytic edge pull (k = 23, shrunk to
    14 at >= 75 % coverage), with the paper's recentering and random recovery; each switchable."""

    name = "aep"
    Params = EdgePullParams

    def pull(self, obs: Observation) -> Action:
        return edge_pull(obs, self.params, self.rng)


class ComDropPolicy(Policy):
    """DROP's dynamic step on its own: a centre-of-mass drop every action (the data DROP's
    transition model of drops is fitted on; the DROP algorithm itself is `drop`)."""

    name = "com_drop"

    def act(self, obs: Observation, privileged=None) -> Action:
        return Action("drop")
