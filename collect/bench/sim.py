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


def run_family_bench(make_cell, families: list[str], cfg: PrimitiveConfig, crumples: int = 5) -> dict:
    """Each family's figures beside the default shirt's, in one run: the shirt first and again last
    (its two runs show how much the machine drifted), each other family in between.
    `make_cell(family)` builds the cell of that family with the run's other overrides."""
    order = ["tshirt", *[f for f in families if f != "tshirt"], "tshirt"]
    runs = []
    for family in order:
        with make_cell(family) as cell:
            r = run_bench(cell, cfg, crumples=crumples)
            r.update(family=family, vertices=len(cell.mesh.vertices), area_m2=cell.mesh.area)
        runs.append(r)
    first, last = runs[0], runs[-1]
    shirt = {k: (first[k] + last[k]) / 2 for k in ("pick_and_place_s", "crumple_s", "area_m2")}
    rows = []
    for r in runs[1:-1]:
        rows.append(
            {
                "family": r["family"],
                "vertices": r["vertices"],
                "area_m2": r["area_m2"],
                "area_ratio": r["area_m2"] / shirt["area_m2"],
                "pick_and_place_s": r["pick_and_place_s"],
                "pick_and_place_ratio": r["pick_and_place_s"] / shirt["pick_and_place_s"],
                "crumple_s": r["crumple_s"],
                "crumple_ratio": r["crumple_s"] / shirt["crumple_s"],
            }
        )
    return {
        "shirt": {**shirt, "vertices": first["vertices"], "runs": [first, last]},
        "families": rows,
        "drift": last["pick_and_place_s"] / first["pick_and_place_s"],
        "crumples": crumples,
    }


def format_family_bench(r: dict) -> str:
    s = r["shirt"]
    lines = [
        f"per family, beside the default shirt in one run ({r['crumples']} crumples each, medians; goal: <= 1.5x the "
        "shirt's for a garment of similar area):",
        f"  {'family':<11} {'vertices':>8} {'area m2':>8} {'area/shirt':>10} {'pick-place s':>12} {'/shirt':>7} "
        f"{'crumple s':>10} {'/shirt':>7}",
        f"  {'tshirt':<11} {s['vertices']:>8} {s['area_m2']:>8.4f} {1:>10.2f} {s['pick_and_place_s']:>12.3f} {1:>7.2f} "
        f"{s['crumple_s']:>10.2f} {1:>7.2f}",
    ]
    for f in r["families"]:
        lines.append(
            f"  {f['family']:<11} {f['vertices']:>8} {f['area_m2']:>8.4f} {f['area_ratio']:>10.2f} "
            f"{f['pick_and_place_s']:>12.3f} {f['pick_and_place_ratio']:>7.2f} {f['crumple_s']:>10.2f} "
            f"{f['crumple_ratio']:>7.2f}"
        )
    lines.append(f"  the shirt's second run / its first (the machine's drift): {r['drift']:.2f}x pick-and-place")
    return "\n".join(lines)
