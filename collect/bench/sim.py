"""`python -m collect bench`: wall-clock figures of the simulated cell on this machine."""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from collect.cell.config import PrimitiveConfig
from collect.policies.baselines import EdgePullParams, EdgePullPolicy
from collect.recording.rollout import rollout

REAL_CELL_SECONDS_PER_ACTION = 25.6  # the paper's LP0AP1 time per action on the real cell


def run_bench(cell, cfg: PrimitiveConfig, crumples: int = 5, actions_per_crumple: int = 10, renders: int = 50) -> dict:
    # Pure edge pulls: every timed action is one flattening pick-and-place (with the observation after it).
    policy = EdgePullPolicy(
        EdgePullParams(recenter=False, recovery=False), workspace=cell.workspace_bounds, primitives=cfg
    )
    cell.reset()
    cell.observe()  # open the renderer outside the timings
    t_render = []
    for _ in range(renders):
        t = time.perf_counter()
        cell.observe()
        t_render.append(time.perf_counter() - t)
    t_crumple, t_pnp = [], []
    for i in range(crumples):
        t = time.perf_counter()
        result = rollout(
            cell,
            policy,
            np.random.default_rng([0, i]),
            max_actions=actions_per_crumple,
            primitive_config=cfg,
            start="crumpled",
            stop_at_goal=False,
            on_start=lambda obs, state, t=t: t_crumple.append(time.perf_counter() - t),  # the crumple and o_0
            on_step=lambda tr: t_pnp.append(tr.wall_seconds),
        )
        if result.ended.startswith("unstable"):
            raise RuntimeError(f"bench: {result.ended}")
    pnp = float(np.median(t_pnp))
    return {
        "cell": cell.describe(),
        "pick_and_place_s": pnp,
        "crumple_s": float(np.median(t_crumple)),
        "crumple_drops": cfg.crumple_drops,
        "render_ms": 1000 * float(np.median(t_render)),
        "speedup_vs_real_cell": REAL_CELL_SECONDS_PER_ACTION / pnp,
        "samples": {"pick_and_place": len(t_pnp), "crumple": len(t_crumple), "render": len(t_render)},
    }


def format_bench(r: dict) -> str:
    return "\n".join(
        [
            f"cell: {', '.join(f'{k} {v}' for k, v in r['cell'].items())} (medians)",
            f"  flattening pick-and-place incl. render : {r['pick_and_place_s']:.3f} s   (target <= 0.5 s, "
            f"n={r['samples']['pick_and_place']})",
            f"  crumple reset ({r['crumple_drops']} drops)                : {r['crumple_s']:.2f} s    (target <= 5 s, "
            f"n={r['samples']['crumple']})",
            f"  RGB+depth render 640x360               : {r['render_ms']:.1f} ms   (target <= 15 ms, "
            f"n={r['samples']['render']})",
            f"  vs the paper's real cell (25.6 s/action): {r['speedup_vs_real_cell']:.0f}x faster (target >= 50x)",
        ]
    )


def format_ratios(mine: dict, other: dict, other_name: str) -> str:
    """This cell's figures over the other's, measured in the same run."""
    rows = [("flattening pick-and-place", "pick_and_place_s"), ("crumple reset", "crumple_s"), ("render", "render_ms")]
    return "\n".join(
        [f"ratios, this cell / cell={other_name}:"] + [f"  {label:<26}: {mine[k] / other[k]:.2f}x" for label, k in rows]
    )


def run_collect_bench(spec, transitions: int, workers: tuple[int, ...] = (1, 2)) -> dict:
    """Side by side: the same RAND collection with 1 and with 2 workers, in throwaway directories."""

    from collect.recording.collector import collect  # at call time: keeps mcap out of start-up

    spec = dataclasses.replace(spec, n=transitions)
    rows = {}
    with tempfile.TemporaryDirectory(prefix="foldcell-bench-") as tmp:
        for w in workers:
            rows[w] = collect(spec, Path(tmp) / f"w{w}", workers=w, label=f"bench {w} worker(s)")
    base = rows[workers[0]]["transitions_per_second"]
    return {
        "transitions": transitions,
        "per_workers": {
            w: {"transitions_per_second": r["transitions_per_second"], "log_fraction": r["log_fraction"]}
            for w, r in rows.items()
        },
        "speedup": {w: r["transitions_per_second"] / base for w, r in rows.items()},
        "eta_4402_minutes": {w: 4402 / r["transitions_per_second"] / 60 for w, r in rows.items()},
    }


def format_collect_bench(r: dict) -> str:
    lines = [f"collection of {r['transitions']} RAND transitions, side by side:"]
    for w, row in r["per_workers"].items():
        lines.append(
            f"  {w} worker(s): {row['transitions_per_second']:.2f} transitions/s, speed-up {r['speedup'][w]:.2f}x, "
            f"log writing {row['log_fraction']:.1%} of collection time, "
            f"4,402 transitions in ~{r['eta_4402_minutes'][w]:.0f} min"
        )
    lines.append("  (the paper's real cell: about 29 hours for its 4,402 random actions)")
    return "\n".join(lines)
