"""DROP (paper appendix): when to drop and when to pick-and-place, by tabular Q-iteration.

States are coverage discretised into `BINS` (200) even bins over [0, 1] (coverage above 1 falls in
the last bin). Actions: LP0AP1's pick-and-place, whose coverage change is modelled as independent
of the state (P(s' | s, pnp) = s + P(delta)), and the centre-of-mass drop, whose resulting
coverage is modelled as independent of the state (P(s' | s, drop) = P(s' | drop)); both measured
from logged rollouts. Reward -1 per action below the threshold C, 0 at or above it, where states
are absorbing; undiscounted Bellman backups until the values stop changing. The paper finds a
policy that drops below T = 45 % and runs LP0AP1 above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BINS = 200
ACTIONS = ("pnp", "drop")


def to_bin(coverage, bins: int = BINS) -> np.ndarray:
    return np.clip((np.asarray(coverage, np.float64) * bins).astype(int), 0, bins - 1)


def transitions(pnp: list[tuple[float, float]], drop_after: list[float], bins: int = BINS) -> np.ndarray:
    """P[a, s, s'] (2, bins, bins) from (coverage before, after) pairs of pick-and-places and the
    coverages after drops. Pick-and-place: the histogram of bin changes shifted to each s, mass
    beyond either end clipped into the end bins (the appendix's clipping) and rows renormalised."""
    if not pnp or not drop_after:
        raise ValueError(f"DROP fit: needs pick-and-place and drop transitions (got {len(pnp)} and {len(drop_after)})")
    before, after = (to_bin([p[i] for p in pnp], bins) for i in (0, 1))
    deltas, counts = np.unique(after - before, return_counts=True)
    p = np.zeros((2, bins, bins))
    for s in range(bins):
        np.add.at(p[0, s], np.clip(s + deltas, 0, bins - 1), counts)
    p[1] = np.bincount(to_bin(drop_after, bins), minlength=bins)[None, :]
    return p / p.sum(axis=2, keepdims=True)


def q_iteration(p: np.ndarray, goal: np.ndarray, tol: float = 1e-9, max_iter: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """Undiscounted Q-iteration: Q[a, s] = r(s) + sum_s' P[a, s, s'] V[s'], V = max_a Q, with
    r = -1 off the goal and goal states absorbing at value 0. Returns (Q (A, S), V (S)): -V is the
    expected number of actions to reach the goal."""
    goal = np.asarray(goal, bool)
    v = np.zeros(p.shape[1])
    for _ in range(max_iter):
        q = -1.0 + p @ v  # (A, S)
        q[:, goal] = 0.0
        new = q.max(axis=0)
        if np.max(np.abs(new - v)) < tol:
            return q, new
        v = new
    raise RuntimeError(f"Q-iteration did not converge in {max_iter} backups (a goal unreachable from some state?)")


@dataclass(frozen=True)
class DropFit:
    threshold: float  # coverage below which the policy drops (0: never drops)
    policy: np.ndarray  # (S,) action index per bin
    values: np.ndarray  # (S,) V: minus the expected actions to the goal
    p: np.ndarray

    def to_dict(self) -> dict:
        return {"threshold": self.threshold, "bins": len(self.policy), "policy": [ACTIONS[a] for a in self.policy],
                "expected_actions": (-self.values).tolist()}


def fit(pnp: list[tuple[float, float]], drop_after: list[float], goal_coverage: float = 0.96, bins: int = BINS) -> DropFit:
    p = transitions(pnp, drop_after, bins)
    goal = np.arange(bins) >= to_bin(goal_coverage, bins)
    q, v = q_iteration(p, goal)
    policy = np.where(q[1] > q[0] + 1e-12, 1, 0)  # ties go to pick-and-place
    policy[goal] = 0
    drops = np.flatnonzero(policy == 1)
    # The appendix's form: drop below T, pick-and-place above; T is where the last drop bin ends.
    threshold = float((drops.max() + 1) / bins) if len(drops) else 0.0
    return DropFit(threshold, policy, v, p)
