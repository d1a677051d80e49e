"""`python -m collect.bench.env`: env steps/s of foldcell/FoldCellPickPlace-v0 with 1 and 2 async envs.

Both runs use the same seeds: env i is reset with seed + i and steps uniform random actions from
its own generator ([seed, i]), so env 0 does the same work in both runs. A step is one env's
step (a vector step of N envs counts N); the clock starts after the first reset, so autoresets
(crumples) inside the run count, building the envs and the first crumple do not (reported apart).
Workers are spawned (`context="spawn"`), as a process that has rendered must.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import collect


def bench_vector(num_envs: int, steps: int, seed: int, env_kwargs: dict) -> dict:
    if steps < num_envs:
        raise ValueError(f"steps={steps}: expected at least num_envs={num_envs}")
    t0 = time.perf_counter()
    vec = gym.make_vec(
        collect.PICK_PLACE_ENV_ID,
        num_envs=num_envs,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        **env_kwargs,
    )
    try:
        vec.reset(seed=seed)
        startup = time.perf_counter() - t0
        rngs = [np.random.default_rng([seed, i]) for i in range(num_envs)]
        vector_steps = steps // num_envs
        grasped = ends = 0
        t1 = time.perf_counter()
        for _ in range(vector_steps):
            actions = np.stack([r.uniform(-1, 1, 4) for r in rngs]).astype(np.float32)
            _, _, terminated, truncated, info = vec.step(actions)
            grasped += int(np.count_nonzero(info.get("grasped", np.zeros(num_envs))))
            ends += int(np.count_nonzero(terminated | truncated))
        elapsed = time.perf_counter() - t1
    finally:
        vec.close()
    n = vector_steps * num_envs
    return {
        "num_envs": num_envs,
        "steps": n,
        "seconds": elapsed,
        "steps_per_second": n / elapsed,
        "startup_s": startup,
        "grasped": grasped,
        "episode_ends": ends,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m collect.bench.env", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=200, help="env steps per run (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obs", default="rgb", choices=["rgb", "rgbd", "mask"])
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--max-actions", type=int, default=100)
    p.add_argument("--crumple-drops", type=int, default=None, help="default: the primitives config's (6)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    a = p.parse_args(argv)
    if a.steps < 2:
        p.error(f"--steps={a.steps}: expected at least 2 (one vector step of 2 envs)")
    kw = {"obs": a.obs, "resolution": a.resolution, "max_actions": a.max_actions}
    if a.crumple_drops is not None:
        kw["primitive_config"] = {"crumple_drops": a.crumple_drops}
    rows = [bench_vector(n, a.steps, a.seed, kw) for n in (1, 2)]
    if a.json:
        print(json.dumps({"env_kwargs": kw, "seed": a.seed, "runs": rows}))
        return 0
    drops = a.crumple_drops if a.crumple_drops is not None else 6
    print(
        f"{collect.PICK_PLACE_ENV_ID} obs={a.obs} resolution={a.resolution} max_actions={a.max_actions} "
        f"crumple_drops={drops}, uniform random actions, seed {a.seed}, async envs (spawn):"
    )
    base = rows[0]["steps_per_second"]
    for r in rows:
        print(
            f"  {r['num_envs']} env(s): {r['steps_per_second']:.2f} steps/s "
            f"({r['steps']} steps in {r['seconds']:.1f} s, "
            f"speed-up {r['steps_per_second'] / base:.2f}x; {r['grasped']} grasped, {r['episode_ends']} episode ends; "
            f"start-up and first crumple {r['startup_s']:.1f} s)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
