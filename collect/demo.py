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

K_FAR, K_NEAR, SHRINK_AT = 23.0, 14.0, 0.75  # AEP gains, shrunk at high coverage (paper appendix)


def edge_pull_action(mask: np.ndarray, rng: np.random.Generator, cov: float, width: int, height: int):
    """AEP: pick uniform in the 40 px edge band, place by the analytic edge pull."""
    band = perception.edge_band(mask)
    p0 = perception.sample_pixel(band if band.any() else mask, rng)
    k = K_NEAR if cov >= SHRINK_AT else K_FAR
    p1 = np.clip(perception.edge_pull_place(mask, p0, k), [0, 0], [width - 1, height - 1])
    return p0, p1


def run_demo(cell, cfg: PrimitiveConfig, seed: int, max_actions: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    cell.reset()
    primitives.crumple(cell, rng, cfg=cfg)
    obs = cell.observe()
    before = obs.rgb
    cov = [perception.coverage(perception.garment_mask(obs.rgb))]
    bar = tqdm(range(max_actions), desc="edge-pull", unit="action")
    for _ in bar:
        mask = perception.garment_mask(obs.rgb)
        if cov[-1] >= 0.96 or not mask.any():
            break
        try:
            if primitives.recenter_needed(obs, cell, cfg):
                primitives.recenter(cell, obs, rng, cfg=cfg)
            else:
                p0, p1 = edge_pull_action(mask, rng, cov[-1], obs.camera.width, obs.camera.height)
                primitives.pick_and_place(cell, obs, p0, p1, cfg=cfg)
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
