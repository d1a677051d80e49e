"""Demo job: crumple the shirt, flatten it with the analytic edge pull, save before/after images."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from collect import perception, primitives
from collect.cell import SimulationUnstable
from collect.config import PrimitiveConfig
from collect.policies import EdgePullPolicy


def run_demo(cell, cfg: PrimitiveConfig, seed: int, max_actions: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    policy = EdgePullPolicy(workspace=cell.workspace_bounds, primitives=cfg)
    policy.reset(rng)
    cell.reset()
    primitives.crumple(cell, rng, cfg=cfg)
    obs = cell.observe()
    before = obs.rgb
    cov = [perception.coverage(perception.garment_mask(obs.rgb))]
    bar = tqdm(range(max_actions), desc="edge-pull", unit="action")
    for _ in bar:
        if policy.done(obs):
            break
        action = policy.act(obs)
        try:
            primitives.run_primitive(cell, obs, action.primitive, action.pick_px, action.place_px, rng, cfg=cfg)
        except SimulationUnstable as err:
            tqdm.write(f"warning: {err}")
        obs = cell.observe()
        cov.append(perception.coverage(perception.garment_mask(obs.rgb)))
        bar.set_postfix(coverage=f"{cov[-1]:.1%}")
    image = np.concatenate([before, obs.rgb], axis=1)[..., ::-1]
    cv2.imwrite(str(out / "before_after.png"), image)
    summary = {"seed": seed, "actions": len(cov) - 1, "coverage": [round(c, 4) for c in cov]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
