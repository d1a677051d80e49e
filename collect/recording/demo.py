"""Demo job: crumple the shirt, flatten it with the analytic edge pull, save before/after images."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from collect.cell.config import PrimitiveConfig
from collect.policies.baselines import EdgePullPolicy
from collect.recording.rollout import rollout


def run_demo(cell, cfg: PrimitiveConfig, seed: int, max_actions: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    policy = EdgePullPolicy(workspace=cell.workspace_bounds, primitives=cfg)
    with tqdm(total=max_actions, desc="edge-pull", unit="action") as bar:

        def progress(tr) -> None:
            bar.update(1)
            bar.set_postfix(coverage=f"{tr.next_observation.coverage:.1%}")

        result = rollout(
            cell, policy, np.random.default_rng(seed), max_actions=max_actions, primitive_config=cfg, on_step=progress
        )
    if result.ended.startswith("unstable"):
        tqdm.write(f"warning: {result.ended}")
    image = np.concatenate([result.first.rgb, result.last.rgb], axis=1)[..., ::-1]
    cv2.imwrite(str(out / "before_after.png"), image)
    summary = {
        "seed": seed,
        "actions": result.transitions,
        "ended": result.ended,
        "coverage": [round(c, 4) for c in result.coverage],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
