"""`python -m collect bench`: wall-clock figures of the simulated cell on this machine."""

from __future__ import annotations

import time

import numpy as np

from collect import primitives
from collect.config import PrimitiveConfig
from collect.policies import EdgePullPolicy

REAL_CELL_SECONDS_PER_ACTION = 25.6  # the paper's LP0AP1 time per action on the real cell


def run_bench(cell, cfg: PrimitiveConfig, crumples: int = 5, actions_per_crumple: int = 10, renders: int = 50) -> dict:
    rng = np.random.default_rng(0)
    # Pure edge pulls: every timed action is one flattening pick-and-place.
    policy = EdgePullPolicy(recenter=False, recovery=False, workspace=cell.workspace_bounds, primitives=cfg)
    policy.reset(rng)
    cell.reset()
    cell.observe()  # open the renderer outside the timings
    t_render = []
    for _ in range(renders):
        t = time.perf_counter()
        cell.render()
        t_render.append(time.perf_counter() - t)
    t_crumple, t_pnp = [], []
    for _ in range(crumples):
        cell.reset()
        t = time.perf_counter()
        primitives.crumple(cell, rng, cfg=cfg)
        t_crumple.append(time.perf_counter() - t)
        obs = cell.observe()
        for _ in range(actions_per_crumple):
            action = policy.act(obs)
            t = time.perf_counter()
            primitives.pick_and_place(cell, obs, action.pick_px, action.place_px, cfg=cfg)
            obs = cell.observe()  # an action includes the observation that follows it
            t_pnp.append(time.perf_counter() - t)
    pnp = float(np.median(t_pnp))
    return {
        "vertices": int(cell.model.nflexvert),
        "selfcollide": bool(cell.config.garment.selfcollide),
        "pick_and_place_s": pnp,
        "crumple_s": float(np.median(t_crumple)),
        "render_ms": 1000 * float(np.median(t_render)),
        "speedup_vs_real_cell": REAL_CELL_SECONDS_PER_ACTION / pnp,
        "samples": {"pick_and_place": len(t_pnp), "crumple": len(t_crumple), "render": len(t_render)},
    }


def format_bench(r: dict) -> str:
    return "\n".join(
        [
            f"sim cell: {r['vertices']} cloth vertices, self-collision {'on' if r['selfcollide'] else 'off'} (medians)",
            f"  flattening pick-and-place incl. render : {r['pick_and_place_s']:.3f} s   (target <= 0.5 s, n={r['samples']['pick_and_place']})",
            f"  crumple reset (6 drops)                : {r['crumple_s']:.2f} s    (target <= 5 s, n={r['samples']['crumple']})",
            f"  RGB+depth render 640x360               : {r['render_ms']:.1f} ms   (target <= 15 ms, n={r['samples']['render']})",
            f"  vs the paper's real cell (25.6 s/action): {r['speedup_vs_real_cell']:.0f}x faster (target >= 50x)",
        ]
    )
