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

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from collect.recording.files import write_atomic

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


def q_iteration(
    p: np.ndarray, goal: np.ndarray, tol: float = 1e-9, max_iter: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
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
        return {
            "threshold": self.threshold,
            "bins": len(self.policy),
            "policy": [ACTIONS[a] for a in self.policy],
            "expected_actions": (-self.values).tolist(),
        }


def fit(
    pnp: list[tuple[float, float]], drop_after: list[float], goal_coverage: float = 0.96, bins: int = BINS
) -> DropFit:
    p = transitions(pnp, drop_after, bins)
    goal = np.arange(bins) >= to_bin(goal_coverage, bins)
    q, v = q_iteration(p, goal)
    policy = np.where(q[1] > q[0] + 1e-12, 1, 0)  # ties go to pick-and-place
    policy[goal] = 0
    drops = np.flatnonzero(policy == 1)
    # The appendix's form: drop below T, pick-and-place above; T is where the last drop bin ends.
    threshold = float((drops.max() + 1) / bins) if len(drops) else 0.0
    return DropFit(threshold, policy, v, p)


# ---- `python -m evaluate drop-fit LOGS...` ---------------------------------------------------

FIT_FILE = "drop_fit.json"
PLOT_FILE = "drop_fit.png"


def transitions_from_logs(
    sources: list[Path], pnp_policy: str = "lp0ap1"
) -> tuple[list[tuple[float, float]], list[float], list[str]]:
    """(before, after) coverage of every flattening pick-and-place that `pnp_policy` chose and the
    coverage after every drop, from complete episode logs (files, or directories searched for
    `*.mcap`), and the logs read."""
    from collect.recording.log import LogError, read_episode  # at call time: keeps cv2, mcap out of start-up

    files: list[Path] = []
    for s in sources:
        s = Path(s)
        if s.is_dir():
            files += sorted(p for p in s.rglob("*.mcap") if "crashed" not in p.parts)
        elif s.is_file():
            files.append(s)
        else:
            raise ValueError(f"{s}: no such log file or directory")
    pnp, drops = [], []
    for f in files:
        try:
            ep = read_episode(f, salvage=False)
        except (LogError, OSError, ValueError) as err:  # a LogError names the file and what is wrong with it
            raise ValueError(
                str(err) if isinstance(err, LogError) else f"{f}: not a readable complete episode log ({err})"
            ) from None
        for st in ep.steps:
            a, r = st.action, st.record
            if a.get("primitive") == "drop":
                drops.append(float(r["coverage_after"]))
            elif a.get("primitive") == "flatten" and a.get("policy") == pnp_policy:
                pnp.append((float(r["coverage_before"]), float(r["coverage_after"])))
    return pnp, drops, [str(f) for f in files]


def write_fit(
    out: Path, sources: list[Path], pnp_policy: str = "lp0ap1", goal_coverage: float = 0.96, bins: int = BINS
) -> dict:
    """Fit DROP from the logs under `sources` into `out`: drop_fit.json (the threshold, the policy
    and expected actions per bin, the counts and the logs used) and drop_fit.png (expected actions
    to C of each action by coverage, and the two measured distributions)."""

    pnp, drops, files = transitions_from_logs(sources, pnp_policy)
    f = fit(pnp, drops, goal_coverage, bins)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    q, _ = q_iteration(f.p, np.arange(bins) >= to_bin(goal_coverage, bins))
    result = {
        **f.to_dict(),
        "override": f"policy.drop_below={f.threshold:g}",
        "pnp_policy": pnp_policy,
        "pnp_transitions": len(pnp),
        "drops": len(drops),
        "goal_coverage": goal_coverage,
        "expected_actions_pnp": (-q[0]).tolist(),
        "expected_actions_drop": (-q[1]).tolist(),
        "logs": files,
    }
    write_atomic(out / FIT_FILE, json.dumps(result, indent=1))
    _plot(out / PLOT_FILE, q, pnp, drops, f.threshold, goal_coverage, bins)
    return result


def _plot(path: Path, q: np.ndarray, pnp, drops, threshold: float, goal: float, bins: int) -> None:
    """Three panels drawn with OpenCV: expected actions to C by coverage for each action (the
    policy takes the lower), the coverage change of a pick-and-place, the coverage after a drop."""
    import cv2  # at call time: keeps cv2 out of start-up

    W, H, pad = 1200, 360, 50
    img = np.full((H, W, 3), 255, np.uint8)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    panels = [
        (pad, "expected actions to C vs coverage"),
        (pad + 400, "pick-and-place: coverage change"),
        (pad + 800, "coverage after a drop"),
    ]
    pw, ph, top = 320, 250, 50

    def frame(x0, title):
        cv2.rectangle(img, (x0, top), (x0 + pw, top + ph), black, 1)
        cv2.putText(img, title, (x0, top - 15), font, 0.5, black, 1, cv2.LINE_AA)

    for x0, title in panels:
        frame(x0, title)
    cov = (np.arange(bins) + 0.5) / bins
    vmax = float(np.nanmax(np.where(np.isfinite(-q), -q, np.nan))) or 1.0
    for a, colour in ((0, (180, 119, 31)), (1, (14, 127, 255))):
        pts = np.stack([pad + cov * pw, top + ph - (-q[a]) / vmax * ph], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
    for x, label, colour in ((threshold, f"T={threshold:.0%}", (0, 0, 200)), (goal, "C", black)):
        xx = int(pad + x * pw)
        cv2.line(img, (xx, top), (xx, top + ph), colour, 1)
        cv2.putText(img, label, (xx + 3, top + 15), font, 0.45, colour, 1, cv2.LINE_AA)
    cv2.putText(img, "blue: pick-and-place, orange: drop", (pad, top + ph + 25), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(img, f"{vmax:.0f}", (pad - 40, top + 10), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(img, "0", (pad - 20, top + ph), font, 0.45, black, 1, cv2.LINE_AA)
    for x0, values, lo, hi in ((pad + 400, [b - a for a, b in pnp], -0.5, 0.5), (pad + 800, list(drops), 0.0, 1.2)):
        h, _ = np.histogram(values, bins=40, range=(lo, hi))
        h = h / max(1, h.max())
        for k, v in enumerate(h):
            x = x0 + int(k * pw / 40)
            cv2.rectangle(img, (x, top + ph - int(v * ph)), (x + int(pw / 40) - 1, top + ph), (120, 120, 120), -1)
        cv2.putText(img, f"{lo:g}", (x0, top + ph + 18), font, 0.4, black, 1, cv2.LINE_AA)
        cv2.putText(img, f"{hi:g}", (x0 + pw - 25, top + ph + 18), font, 0.4, black, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
