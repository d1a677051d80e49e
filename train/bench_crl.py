"""`python -m train.bench_crl`: CRL action selection, batched vs naive scoring, side by side.

Naive scoring passes the image through the encoder once per action; batched scoring encodes it
once and runs only the small head over all actions. Both score the same samples; the naive time
is measured on a subset and scaled to the full count (a full naive run takes tens of minutes).
"""

from __future__ import annotations

import argparse
import time

import torch

from train.models import CoverageCRL


def run(actions: int = 10_000, naive_subset: int = 20, side: int = 360, backbone: str = "resnet34") -> dict:
    torch.manual_seed(0)
    model = CoverageCRL(backbone).eval()
    obs, acts = torch.rand(1, 3, side, side), torch.rand(actions, 4)
    with torch.no_grad():
        model.encoder(obs)  # warm-up
        t = time.perf_counter()
        fast = model.score_actions(obs, acts)
        batched = time.perf_counter() - t
        t = time.perf_counter()
        naive_scores = torch.stack([model(obs, a[None])[0] for a in acts[:naive_subset]])
        naive = (time.perf_counter() - t) / naive_subset * actions
        t = time.perf_counter()
        model.encoder(obs)
        encoder = time.perf_counter() - t
    assert torch.allclose(naive_scores, fast[:naive_subset], atol=1e-5), "batched and naive scores differ"
    return {"actions": actions, "batched_s": batched, "naive_s": naive, "encoder_pass_s": encoder, "speedup": naive / batched}


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m train.bench_crl")
    p.add_argument("--actions", type=int, default=10_000)
    p.add_argument("--naive-subset", type=int, default=20)
    p.add_argument("--side", type=int, default=360)
    p.add_argument("--backbone", default="resnet34")
    a = p.parse_args()
    r = run(a.actions, a.naive_subset, a.side, a.backbone)
    print(f"CRL decision over {r['actions']} actions ({a.backbone}, {a.side}x{a.side}, CPU):")
    print(f"  batched (one encoder pass + batched head): {r['batched_s']:.2f} s   (one encoder pass alone: {r['encoder_pass_s']:.2f} s)")
    print(f"  naive (encoder per action, {a.naive_subset} timed, scaled): {r['naive_s']:.0f} s")
    print(f"  speed-up: {r['speedup']:.0f}x (target >= 100x); the scores agree")


if __name__ == "__main__":
    main()
