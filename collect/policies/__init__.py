"""The policy interface: `act(observation) -> Action`, and the paper's supervision of flattening.

A policy sees what a real cell gives (the `Observation`); a sim-only policy that needs privileged
state says so with `needs_privileged = True` and receives a `SimState` too. Its parameters are one
typed dataclass, `Params` (defaults and accepted ranges in one place; `conf/policy/<name>.yaml`
only names the class). Adding a policy is one class (collect/policies/baselines.py, or in a later
stage) and one YAML naming it. Policies keep their own per-episode state and are reset with the episode's generator.
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from collect.cell import Observation, perception
from collect.cell.config import ConfigError, PrimitiveConfig, param, parse
from collect.cell.primitives import PRIMITIVES


@dataclass
class Action:
    primitive: str  # one of collect.cell.primitives.PRIMITIVES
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
        self.primitives = (
            primitives if isinstance(primitives, PrimitiveConfig) else PrimitiveConfig(**(primitives or {}))
        )
        self.workspace = np.asarray(workspace if workspace is not None else DEFAULT_WORKSPACE, dtype=np.float64)
        if self.workspace.shape != (2, 2) or not np.all(self.workspace[1] > self.workspace[0]):
            raise ConfigError(
                f"{self.name}.workspace={workspace!r}: expected [[x_min, y_min], [x_max, y_max]] with max > min"
            )
        self.rng = np.random.default_rng(0)

    @classmethod
    def for_cell(cls, cell, primitives=None, **params) -> Policy:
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
