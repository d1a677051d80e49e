"""Primitive-level policies: `act(observation) -> Action`, one small class per algorithm.

A policy sees what a real cell gives (the `Observation`); a sim-only policy that needs privileged
state says so with `needs_privileged = True` and receives a `SimState` too. Policies keep their own
per-episode state (coverage history) and are reset with the episode's random generator.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from collect import perception
from collect.cell import Observation
from collect.config import ConfigError, PrimitiveConfig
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


class Policy(abc.ABC):
    name: str = "policy"
    needs_privileged = False
    start = "crumpled"  # an episode starts from the crumple reset; "flat" for folding policies

    def __init__(self, workspace=None, primitives: PrimitiveConfig | dict | None = None):
        self.primitives = primitives if isinstance(primitives, PrimitiveConfig) else PrimitiveConfig(**(primitives or {}))
        self.workspace = np.asarray(workspace if workspace is not None else DEFAULT_WORKSPACE, dtype=np.float64)
        if self.workspace.shape != (2, 2) or not np.all(self.workspace[1] > self.workspace[0]):
            raise ConfigError(f"{self.name}.workspace={workspace!r}: expected [[x_min, y_min], [x_max, y_max]] with max > min")
        self.rng = np.random.default_rng(0)
        self.coverage_history: list[float] = []

    @classmethod
    def for_cell(cls, cell, **kwargs) -> "Policy":
        """Build for a cell (its workspace); the Hydra `_target_` of every policy config."""
        return cls(workspace=cell.workspace_bounds.tolist(), **kwargs)

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.coverage_history = []

    def done(self, obs: Observation) -> bool:
        """Whether the episode's goal is reached (flat: 96 % coverage); data collection ignores it."""
        return perception.coverage(perception.garment_mask(obs.rgb)) >= FLAT_THRESHOLD

    @abc.abstractmethod
    def act(self, obs: Observation, privileged=None) -> Action: ...

    def config(self) -> dict[str, Any]:
        return {"name": self.name}


FLAT_THRESHOLD = 0.96  # the paper's C = 45,000 of 47,000 px
DEFAULT_WORKSPACE = [[-0.35, -0.25], [0.35, 0.25]]  # SimCell's 0.7 m x 0.5 m mat, world metres


def workspace_pixels(obs: Observation, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The workspace rectangle (world bounds at z = 0) in pixels, clipped to the image."""
    lo, hi = bounds
    corners = obs.camera.project(np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], 0.0]]))
    top = np.array([obs.camera.width - 1, obs.camera.height - 1], dtype=np.float64)
    return np.clip(corners.min(0), 0, top), np.clip(corners.max(0), 0, top)


class RandomPolicy(Policy):
    """RAND: pick uniform on the garment mask; place uniform in the workspace, resampled while it is
    more than `max_fraction` of the workspace away from the pick in x or y (paper appendix)."""

    name = "rand"

    def __init__(self, max_fraction: float = 0.5, workspace=None, primitives=None):
        super().__init__(workspace, primitives)
        if not 0 < max_fraction <= 1:
            raise ConfigError(f"rand.max_fraction={max_fraction!r}: expected a value in (0, 1]")
        self.max_fraction = max_fraction

    def act(self, obs: Observation, privileged=None) -> Action:
        mask = perception.garment_mask(obs.rgb)
        p0 = perception.sample_pixel(mask, self.rng)
        if p0 is None:
            return Action("drop", info={"reason": "no garment in view"})
        lo, hi = workspace_pixels(obs, self.workspace)
        limit = self.max_fraction * (hi - lo)
        # Uniform on the workspace points within `limit` of the pick: the same distribution as
        # resampling until one is, without a loop that never ends for a pick far off the mat.
        centre = np.clip(p0, lo, hi)
        box_lo, box_hi = np.maximum(lo, centre - limit), np.minimum(hi, centre + limit)
        p1 = np.floor(self.rng.uniform(box_lo, box_hi + 1)).clip(box_lo, box_hi)
        return Action("flatten", p0, p1)

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "workspace": self.workspace.tolist(), "max_fraction": self.max_fraction}


class EdgePullPolicy(Policy):
    """AEP: pick uniform in the 40 px edge band, place by the analytic edge pull (k = 23, shrunk to
    14 at >= 75 % coverage), with the paper's recentering and random recovery; each switchable."""

    name = "aep"

    def __init__(
        self,
        k_far: float = 23.0,
        k_near: float = 14.0,
        shrink_at: float = 0.75,
        edge_band_px: int = perception.EDGE_BAND_PX,
        shrink: bool = True,
        recenter: bool = True,
        recovery: bool = True,
        recovery_below: float = 0.75,
        recovery_min_actions: int = 5,
        workspace=None,
        primitives=None,
    ):
        super().__init__(workspace, primitives)
        for key, v in (("k_far", k_far), ("k_near", k_near)):
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"aep.{key}={v!r}: expected a finite gain >= 0")
        if not 1 <= int(edge_band_px) <= 200:
            raise ConfigError(f"aep.edge_band_px={edge_band_px!r}: expected an integer in [1, 200]")
        self.k_far, self.k_near, self.shrink_at = float(k_far), float(k_near), float(shrink_at)
        self.edge_band_px = int(edge_band_px)
        self.shrink, self.recenter, self.recovery = bool(shrink), bool(recenter), bool(recovery)
        self.recovery_below, self.recovery_min_actions = float(recovery_below), int(recovery_min_actions)

    def stalled(self) -> bool:
        """Paper: coverage < 75 %, >= 5 actions so far, last 2 worse on average than the 2 before."""
        h = self.coverage_history
        if len(h) < max(self.recovery_min_actions, 4) + 1 or h[-1] >= self.recovery_below:
            return False
        return float(np.mean(h[-2:])) < float(np.mean(h[-4:-2]))

    def act(self, obs: Observation, privileged=None) -> Action:
        mask = perception.garment_mask(obs.rgb)
        if not mask.any():
            return Action("drop", info={"reason": "no garment in view"})
        cov = perception.coverage(mask)
        self.coverage_history.append(cov)
        com = perception.center_of_mass(mask)
        center_px = obs.camera.project(np.array([*self.workspace.mean(0), 0.0]))
        if self.recenter and np.any(np.abs(com - center_px) > self.primitives.recenter_threshold_px):
            return Action("recenter", info={"reason": "centre of mass off centre"})
        if self.recovery and self.stalled():
            return Action("recover", info={"reason": "coverage stalled"})
        band = perception.edge_band(mask, self.edge_band_px)
        p0 = perception.sample_pixel(band if band.any() else mask, self.rng)
        k = self.k_near if (self.shrink and cov >= self.shrink_at) else self.k_far
        p1 = perception.edge_pull_place(mask, p0, k)
        p1 = np.clip(p1, [0, 0], [obs.camera.width - 1, obs.camera.height - 1])
        return Action("flatten", p0, p1, info={"k": k})

    def config(self) -> dict[str, Any]:
        keys = ("k_far", "k_near", "shrink_at", "edge_band_px", "shrink", "recenter", "recovery", "recovery_below", "recovery_min_actions")
        return {"name": self.name, **{k: getattr(self, k) for k in keys}}


class DropPolicy(Policy):
    """DROP's dynamic step on its own: a centre-of-mass drop every action."""

    name = "drop"

    def act(self, obs: Observation, privileged=None) -> Action:
        return Action("drop")
