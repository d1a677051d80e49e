"""`python -m train.bench_crl [--json]`: one whole CRL decision on a real observation, side by side
with its network part and with naive scoring.

- `decision_s`: `CRLPolicy.act` on a crumpled shirt of the simulated cell — sampling the candidate
  actions (vectorised, one mask), the crop, one encoder pass and the batched head, the argmax.
- `network_s`: the encoder pass and the batched head alone, on the same candidates.
- `naive_s`: an encoder pass per candidate (timed on a subset, scaled to all of them).
The policy loads a checkpoint in the training format written here with random weights (timings do
not depend on the weights).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from train.checkpoints import weights_sha256
from train.models import CoverageCRL


def write_checkpoint(path: Path, backbone: str, side: int) -> None:
    torch.manual_seed(0)
    model = CoverageCRL(backbone).eval()
    net = {
        "backbone": backbone,
        "pretrained": None,
    }  # plain settings: the model name picks the class (train.checkpoints)
    state = {f"model.{k}": v for k, v in model.state_dict().items()}
    meta = {
        "model": "crl",
        "net": net,
        "resolution": side,
        "crop": 360,
        "weights_sha256": weights_sha256(model.state_dict()),
    }
    torch.save({"state_dict": state, "foldcell": meta}, path)


def _median(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def run(
    actions: int = 10_000, naive_subset: int = 20, side: int = 360, backbone: str = "resnet34", repeats: int = 3
) -> dict:
    from collect.compose import make_cell  # at call time: keeps cv2, gymnasium out of start-up
    from train.learned_policies import CRLPolicy  # at call time: keeps cv2, gymnasium, pyarrow out of start-up

    with tempfile.TemporaryDirectory() as tmp, make_cell() as cell:
        ckpt = Path(tmp) / "crl.ckpt"
        write_checkpoint(ckpt, backbone, side)
        policy = CRLPolicy.for_cell(cell, ckpt=str(ckpt), samples=actions)
        rng = np.random.default_rng(0)
        cell.reset("crumpled", rng)
        obs = cell.observe()
        policy.reset(rng)
        with torch.no_grad():
            policy.act(obs)  # warm-up
            decision = _median(lambda: policy.act(obs), repeats)
            cands = policy.candidates(obs)
            sampling = _median(lambda: policy.candidates(obs), repeats)
            network = _median(lambda: policy.scores(obs, cands), repeats)
            fast = policy.scores(obs, cands)
            from datasets.augment import transform_points  # at call time: keeps cv2 out of start-up
            from datasets.torch_data import (
                points_to_unit,  # at call time: keeps cv2, gymnasium, pyarrow out of start-up
            )
            from train.learned_policies import (  # at call time: keeps cv2, gymnasium, pyarrow out of start-up
                centre_origin,
                model_input,
            )

            x, m = model_input(obs.rgb, centre_origin(obs.rgb, 360), 360, side)
            q, _ = transform_points(m, cands[:naive_subset].reshape(-1, 2), (side, side))
            acts = torch.from_numpy(points_to_unit(q, side).reshape(-1, 4)).float()
            t = time.perf_counter()
            naive_scores = torch.stack([policy.net(x, a[None])[0] for a in acts])
            naive = (time.perf_counter() - t) / naive_subset * len(cands)
    if not np.allclose(naive_scores.numpy(), fast[:naive_subset], atol=1e-5):
        raise AssertionError("batched and naive scores differ")
    return {
        "actions": int(len(cands)),
        "backbone": backbone,
        "side": side,
        "decision_s": decision,
        "sampling_s": sampling,
        "network_s": network,
        "naive_s": naive,
        "decision_over_network": decision / network,
        "speedup_vs_naive": naive / decision,
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
    }


def main() -> None:
    p = argparse.ArgumentParser(
        prog="python -m train.bench_crl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--actions", type=int, default=10_000)
    p.add_argument("--naive-subset", type=int, default=20)
    p.add_argument("--side", type=int, default=360)
    p.add_argument("--backbone", default="resnet34")
    p.add_argument("--repeats", type=int, default=3, help="decisions timed (median)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    a = p.parse_args()
    r = run(a.actions, a.naive_subset, a.side, a.backbone, a.repeats)
    if a.json:
        print(json.dumps(r))
        return
    print(f"CRL decision over {r['actions']} actions ({a.backbone}, {a.side}x{a.side}, CPU, median of {a.repeats}):")
    print(
        "  whole decision (sampling + encode + head): "
        f"{r['decision_s']:.2f} s   (sampling alone {r['sampling_s'] * 1000:.0f} ms)"
    )
    print(
        f"  network alone (one encoder pass + batched head): {r['network_s']:.2f} s   -> decision / network = "
        f"{r['decision_over_network']:.2f} (target <= 1.3)"
    )
    print(
        f"  naive (encoder per action, {a.naive_subset} timed, scaled): "
        f"{r['naive_s']:.0f} s   -> {r['speedup_vs_naive']:.0f}x; the scores agree"
    )


if __name__ == "__main__":
    main()
