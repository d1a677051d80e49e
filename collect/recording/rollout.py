"""One episode of a policy on a cell: foldcell's only episode loop.

Collection, the demo, the ORACLE's evaluation, the benchmark, the Gym env and the evaluation stage
all run episodes through `Episode` (step by step, as the Gym env does) or `rollout` (a policy to
the end). What each caller adds — a log writer, a progress bar, metrics, a stop rule — comes in
through hooks. `SimulationUnstable` is handled here, once: the episode ends with
`ended = "unstable: ..."`, and the broken transition is never returned as a valid one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from collect.cell import (
    Cell,
    Observation,
    PrivilegedCell,
    SimState,
    SimulationUnstable,
    primitives,
)
from collect.cell.config import PrimitiveConfig


@dataclass
class Transition:
    """One executed action: o_t, a_t, the primitive's result, o_t+1 (and true states in sim)."""

    index: int
    observation: Observation
    state: SimState | None
    action: object  # collect.policies.Action
    result: primitives.PrimitiveResult
    next_observation: Observation
    next_state: SimState | None
    sim_seconds: float  # the cell's clock across the action
    wall_seconds: float  # primitive and next observation

    def record(self) -> dict:
        """The step record every log and table uses: coverage before/after, time, grasp, flags."""
        flags = [] if self.result.grasped else ["missed"]
        if "skipped" in self.result.info:
            flags.append("skipped")
        o, n = self.observation, self.next_observation
        return {
            "coverage_before_px": o.coverage_px,
            "coverage_after_px": n.coverage_px,
            "coverage_before": o.coverage,
            "coverage_after": n.coverage,
            "true_coverage_before_px": self.state.true_coverage_px if self.state else None,
            "true_coverage_after_px": self.next_state.true_coverage_px if self.next_state else None,
            "sim_seconds": self.sim_seconds,
            "grasped": int(self.result.grasped),
            "flags": flags,
        }


class Episode:
    """An episode driven one action at a time: `start` gives o_0, each `step(action)` runs one
    primitive and returns its transition, or None when the simulation went unstable (then
    `ended` says so and the episode is over)."""

    def __init__(
        self,
        cell: Cell,
        rng: np.random.Generator,
        primitive_config: PrimitiveConfig | dict | None = None,
        privileged: bool | None = None,
    ):
        self.cell, self.rng = cell, rng
        self.cfg = (
            primitive_config
            if isinstance(primitive_config, PrimitiveConfig)
            else PrimitiveConfig(**(primitive_config or {}))
        )
        if privileged and not isinstance(cell, PrivilegedCell):
            raise ValueError(f"privileged state asked of a {type(cell).__name__}, which is not a PrivilegedCell")
        self.privileged = isinstance(cell, PrivilegedCell) if privileged is None else bool(privileged)
        self.observation: Observation | None = None
        self.state: SimState | None = None
        self.steps = 0
        self.ended: str | None = None

    def _observe(self) -> tuple[Observation, SimState | None]:
        obs = self.cell.observe()
        return obs, (self.cell.privileged(obs.depth) if self.privileged else None)

    def start(self, start: str = "crumpled") -> Observation:
        """Bring the garment to `start` (collect.cell.START_STATES) and observe o_0."""
        self.cell.reset(start, self.rng, self.cfg)
        self.observation, self.state = self._observe()
        self.steps, self.ended = 0, None
        return self.observation

    def step(self, action) -> Transition | None:
        if self.observation is None or self.ended is not None:
            raise RuntimeError("Episode.step: start() the episode first (or it has ended: " + str(self.ended) + ")")
        t0, w0 = self.cell.time, time.perf_counter()
        try:
            result = primitives.run_primitive(
                self.cell, self.observation, action.primitive, action.pick_px, action.place_px, self.rng, cfg=self.cfg
            )
            next_obs, next_state = self._observe()
        except SimulationUnstable as err:
            self.ended = f"unstable: {err}"  # the cell was reset: this transition is not a valid one
            return None
        tr = Transition(
            self.steps,
            self.observation,
            self.state,
            action,
            result,
            next_obs,
            next_state,
            self.cell.time - t0,
            time.perf_counter() - w0,
        )
        self.observation, self.state = next_obs, next_state
        self.steps += 1
        return tr


@dataclass
class EpisodeResult:
    transitions: int
    ended: str  # "goal", "max_actions", "stopped: <why>" or "unstable: <what>"
    coverage: list[float] = field(default_factory=list)  # o_0 .. o_T as fractions of the flat shirt
    first: Observation | None = None
    last: Observation | None = None
    policy_seconds: float = 0.0  # wall time spent in policy.act (never logged: logs are deterministic)


def rollout(
    cell: Cell,
    policy,
    rng: np.random.Generator,
    *,
    max_actions: int,
    primitive_config: PrimitiveConfig | dict | None = None,
    stop_at_goal: bool = True,
    start: str | None = None,
    on_start: Callable[[Observation, SimState | None], None] | None = None,
    on_step: Callable[[Transition], None] | None = None,
    should_stop: Callable[[int], str | None] | None = None,
) -> EpisodeResult:
    """Run `policy` on `cell` from `start` (default: the policy's own start state) for at most
    `max_actions`, ending early at the policy's goal (`stop_at_goal`), when `should_stop(t)`
    returns a reason, or on an unstable simulation. `on_start(o_0, s_0)` and `on_step(transition)`
    see everything that happens; an exception from a hook ends the episode and propagates."""
    ep = Episode(cell, rng, primitive_config, privileged=True if policy.needs_privileged else None)
    obs = ep.start(start or policy.start)
    policy.reset(rng)
    if on_start is not None:
        on_start(obs, ep.state)
    coverage = [obs.coverage]
    ended = "max_actions"
    thinking = 0.0
    for t in range(max_actions):
        if stop_at_goal and policy.done(ep.observation):
            ended = "goal"
            break
        if should_stop is not None:
            why = should_stop(t)
            if why:
                ended = f"stopped: {why}"
                break
        t0 = time.perf_counter()
        action = policy.act(ep.observation, ep.state if policy.needs_privileged else None)
        thinking += time.perf_counter() - t0
        tr = ep.step(action)
        if tr is None:
            ended = ep.ended
            break
        coverage.append(tr.next_observation.coverage)
        if on_step is not None:
            on_step(tr)
    else:
        if stop_at_goal and policy.done(ep.observation):
            ended = "goal"
    return EpisodeResult(ep.steps, ended, coverage, obs, ep.observation, thinking)
