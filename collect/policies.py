"""Primitive-level policies: `act(observation) -> Action`, one small class per algorithm.

A policy sees what a real cell gives (the `Observation`); a sim-only policy that needs privileged
state says so with `needs_privileged = True` and receives a `SimState` too. Its parameters are one
typed dataclass, `Params` (defaults and accepted ranges in one place; `conf/policy/<name>.yaml`
only names the class). Adding a policy is one class here (or in a later stage) and one YAML
naming it. Policies keep their own per-episode state and are reset with the episode's generator.
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from collect import perception
from collect.cell import Observation
from collect.config import ConfigError, PrimitiveConfig, param, parse
from collect.primitives import PRIMITIVES


@dataclass
class Action:
    primitive: str  # one of collect.primitives.PRIMITIVES
    pick_px: np.ndarray | None = None
    place_px: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)  # why the policy chose it (logged)

    def __post_init__(self):
        if self.primitive not in PRIMITIVES:
            raise ValueError(f"primitive={self.primitive!r}: unknown; expected one of {list(PRIMITIVES)}")


@dataclass(frozen=True)
class NoParams:
    pass


class Policy(abc.ABC):
    name: str = "policy"
    Params: type = NoParams
    needs_privileged = False
    start = "crumpled"  # the episode's start state (collect.cell.START_STATES); "flat" for folding
    task = "flatten"  # what the policy does: flatten or fold (the evaluation it belongs to)

    def __init__(self, params=None, *, workspace=None, primitives: PrimitiveConfig | dict | None = None):
        self.params = params if isinstance(params, self.Params) else parse(self.Params, params, "policy")
        self.primitives = primitives if isinstance(primitives, PrimitiveConfig) else PrimitiveConfig(**(primitives or {}))
        self.workspace = np.asarray(workspace if workspace is not None else DEFAULT_WORKSPACE, dtype=np.float64)
        if self.workspace.shape != (2, 2) or not np.all(self.workspace[1] > self.workspace[0]):
            raise ConfigError(f"{self.name}.workspace={workspace!r}: expected [[x_min, y_min], [x_max, y_max]] with max > min")
        self.rng = np.random.default_rng(0)

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> "Policy":
        """Build for a cell (its workspace) from keyword parameters: the Hydra `_target_` of every
        policy config; each parameter is checked against `Params`."""
        return cls(parse(cls.Params, params, "policy"), workspace=cell.workspace_bounds, primitives=primitives)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def done(self, obs: Observation) -> bool:
        """Whether the episode's goal is reached (flat: the threshold C); data collection may ignore it."""
        return obs.flat

    @abc.abstractmethod
    def act(self, obs: Observation, privileged=None) -> Action: ...

    def config(self) -> dict[str, Any]:
        """The policy's name and every parameter in force (logged with each episode)."""
        return {"name": self.name, **_plain(dataclasses.asdict(self.params))}


def _plain(d: dict) -> dict:
    return {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in d.items()}


DEFAULT_WORKSPACE = [[-0.35, -0.25], [0.35, 0.25]]  # SimCell's 0.7 m x 0.5 m mat, world metres


def workspace_pixels(obs: Observation, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The workspace rectangle (world bounds at z = 0) in pixels, clipped to the image."""
    lo, hi = bounds
    corners = obs.camera.project(np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], 0.0]]))
    top = np.array([obs.camera.width - 1, obs.camera.height - 1], dtype=np.float64)
    return np.clip(corners.min(0), 0, top), np.clip(corners.max(0), 0, top)


def sample_rand_actions(obs: Observation, workspace: np.ndarray, max_fraction: float, rng: np.random.Generator, n: int) -> np.ndarray:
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
    max_fraction: float = param(0.5, 0.0, 1.0, lo_open=True, doc="place within this fraction of the workspace of the pick")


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


# ---- flattening: the paper's supervision around a pull proposer -----------------------------


@dataclass(frozen=True, kw_only=True)
class SupervisionParams:
    """The paper's recentering and random recovery, shared by every flattening policy."""

    recenter: bool = True
    recovery: bool = True
    recovery_below: float = param(0.75, 0.0, 2.0, doc="recovery only below this coverage")
    recovery_min_actions: int = param(5, 0, 10_000, doc="recovery only after this many actions")


class Supervisor:
    """Recentering (the garment's centre of mass more than the threshold off the workspace centre)
    and random recovery (coverage stalled: below 75 %, >= 5 actions since the start or the last
    recovery, the last 2 worse on average than the 2 before) take over from a flattening policy's
    own pull. A recovery starts the count again, as the paper's code clears its coverage buffer:
    without that a stalled shirt gets a run of random pulls, one after another."""

    def __init__(self, params: SupervisionParams, workspace: np.ndarray, primitives: PrimitiveConfig):
        self.params, self.workspace, self.primitives = params, workspace, primitives
        self.coverage_history: list[float] = []

    def reset(self) -> None:
        self.coverage_history = []

    def stalled(self) -> bool:
        h, p = self.coverage_history, self.params
        if len(h) < max(p.recovery_min_actions, 4) + 1 or h[-1] >= p.recovery_below:
            return False
        return float(np.mean(h[-2:])) < float(np.mean(h[-4:-2]))

    def intervene(self, obs: Observation) -> Action | None:
        """The supervisor's action for this observation, or None to let the policy pull."""
        if not obs.mask.any():
            return Action("drop", info={"reason": "no garment in view"})
        self.coverage_history.append(obs.coverage)
        com = perception.center_of_mass(obs.mask)
        center_px = obs.camera.project(np.array([*self.workspace.mean(0), 0.0]))
        if self.params.recenter and np.any(np.abs(com - center_px) > self.primitives.recenter_threshold_px):
            return Action("recenter", info={"reason": "centre of mass off centre"})
        if self.params.recovery and self.stalled():
            self.coverage_history = []
            return Action("recover", info={"reason": "coverage stalled"})
        return None


class FlatteningPolicy(Policy):
    """A flattening policy: `pull(obs)` proposes the pick and place, the `Supervisor` may take over."""

    Params = SupervisionParams

    def __init__(self, params=None, **kwargs):
        super().__init__(params, **kwargs)
        self.supervisor = Supervisor(self.params, self.workspace, self.primitives)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.supervisor.reset()

    def act(self, obs: Observation, privileged=None) -> Action:
        return self.supervisor.intervene(obs) or self.pull(obs)

    @abc.abstractmethod
    def pull(self, obs: Observation) -> Action: ...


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
