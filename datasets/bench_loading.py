"""`python -m datasets.bench_loading DIR`: samples/s of the augmented LP0AP1 loader, 0 vs 2 workers.

Runs `PickHeatmapDataset(DIR, augment=True)` through a `torch.utils.data.DataLoader` (random
sampling with replacement, so a small dataset gives as many samples as asked) at each worker
count, and prints the rates side by side: `steady` excludes the first batch (worker start-up and
the first file reads), `overall` includes it. Then a per-stage profile of one sample in this
process (PNG read, PNG decode, crop+augment warp, heatmap, tensor conversion), which says what
dominates. A dataset without pick labels is benchmarked on the executed pick points of its
transitions as stand-in labels (same cost: one Gaussian per observation), and says so.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import DataLoader, RandomSampler

from collect.recording.log import decode_png
from datasets import augment as A
from datasets import schema as S
from datasets.torch_data import (
    PickHeatmapDataset,
    collate,
    gaussian_heatmap,
    to_chw,
    worker_init_fn,
)


def action_pick_labels(root: Path) -> pa.Table:
    """Stand-in pick labels: each transition's executed pick point on its o_t."""
    rows = []
    for f in sorted((Path(root) / S.TRANSITIONS_DIR).glob("*.parquet")):
        for r in pq.read_table(f, columns=["episode_id", "step", "pick_u", "pick_v"]).to_pylist():
            if r["pick_u"] is not None and r["pick_v"] is not None:
                rows.append(
                    {
                        "episode_id": r["episode_id"],
                        "obs_index": r["step"],
                        "kind": "pick",
                        "u": r["pick_u"],
                        "v": r["pick_v"],
                        "visible": True,
                        "source": "policy",
                        "labeler": "bench",
                        "round": 0,
                    }
                )
    return pa.Table.from_pylist(rows, schema=S.LABELS)


def make_dataset(
    root: Path, resolution: int | None = None, seed: int = 0, decoded_cache_mb: float = 0.0
) -> tuple[PickHeatmapDataset, str]:
    kw = dict(augment=True, seed=seed, resolution=resolution, decoded_cache_mb=decoded_cache_mb)
    try:
        return PickHeatmapDataset(root, **kw), "its pick labels"
    except S.DatasetError:
        labels = action_pick_labels(root)
        if labels.num_rows == 0:
            raise
        return PickHeatmapDataset(root, labels=labels, **kw), "the executed pick points (no pick labels in it)"


def rate(
    root: Path,
    workers: int,
    samples: int = 2000,
    batch_size: int = 8,
    resolution: int | None = None,
    seed: int = 0,
    decoded_cache_mb: float = 0.0,
) -> dict:
    """Samples/s through a DataLoader with `workers` processes (a fresh dataset object: cold caches)."""
    ds, _ = make_dataset(root, resolution, seed, decoded_cache_mb)
    torch.manual_seed(seed)
    sampler = RandomSampler(ds, replacement=True, num_samples=samples)
    loader = DataLoader(
        ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate,
        worker_init_fn=worker_init_fn if workers else None,
        prefetch_factor=4 if workers else None,
    )
    n = 0
    cpu0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    t0 = time.perf_counter()
    first = None
    for batch in loader:
        b = batch["image"].shape[0]
        if first is None:
            first, n_first = time.perf_counter(), b
        n += b
    t1 = time.perf_counter()
    del loader, batch  # the exhausted iterator has joined its workers: their CPU time is counted now
    cpu1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu = [(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime) * 1e3 / n for a, b in zip(cpu0, cpu1)]
    steady = (n - n_first) / (t1 - first) if t1 > first else float("nan")
    return {
        "workers": workers,
        "samples": n,
        "seconds": t1 - t0,
        "overall": n / (t1 - t0),
        "steady": steady,
        "startup_s": first - t0,
        "main_cpu_ms": cpu[0],
        "worker_cpu_ms": cpu[1],
    }


def profile(root: Path, n: int = 200, resolution: int | None = None, seed: int = 0) -> dict[str, float]:
    """Mean milliseconds per sample of each stage, in this process, warm cache."""
    ds, _ = make_dataset(root, resolution, seed)
    side = ds.resolution
    ms = dict.fromkeys(["read", "decode", "warp", "heatmap", "tensor"], 0.0)
    rng = np.random.default_rng(seed)
    ds[0]  # warm the file cache
    for _ in range(n):
        eid, k, ch, xy = ds.samples[int(rng.integers(len(ds.samples)))]
        t = [time.perf_counter()]
        png = ds._store.png(ds.index.files[eid], ds.index.rows[eid], k)
        t.append(time.perf_counter())
        rgb = decode_png(png)
        t.append(time.perf_counter())
        m = ds.matrix(ds._crop_origin(eid, rgb), ds.augmentation.sample(rng, (ds.crop_side, ds.crop_side)))
        img = A.warp_image(rgb, m, (side, side))
        t.append(time.perf_counter())
        q, inside = A.transform_points(m, xy, (side, side))
        heat = torch.from_numpy(gaussian_heatmap(q[inside], side, ds.sigma)[None])
        t.append(time.perf_counter())
        to_chw(img), heat
        t.append(time.perf_counter())
        for key, a, b in zip(ms, t, t[1:]):
            ms[key] += (b - a) * 1e3 / n
    ms["total"] = sum(ms.values())
    return ms


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m datasets.bench_loading", description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path)
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    p.add_argument("--resolution", type=int, default=None, help="output side (default: the 320 px crop)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--decoded-cache-mb", type=float, default=0.0, help="also run with this per-process cache of decoded images"
    )
    args = p.parse_args(argv)
    try:
        ds, what = make_dataset(args.dir, args.resolution, args.seed)
    except S.DatasetError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(
        f"{args.dir}: PickHeatmapDataset(augment=True), {len(ds)} observations labelled by {what}; "
        f"{ds.resolution}x{ds.resolution} output, "
        f"batch {args.batch_size}, {args.samples} samples per run, {os.cpu_count()} CPU(s)"
    )
    results = [rate(args.dir, w, args.samples, args.batch_size, args.resolution, args.seed) for w in args.workers]
    print(f"{'decoding every sample':>30}" + "".join(f"{'num_workers=' + str(r['workers']):>16}" for r in results))
    print(f"{'steady samples/s':>30}" + "".join(f"{r['steady']:>16.0f}" for r in results))
    print(f"{'overall samples/s':>30}" + "".join(f"{r['overall']:>16.0f}" for r in results))
    print(f"{'first batch (s)':>30}" + "".join(f"{r['startup_s']:>16.2f}" for r in results))
    print(
        f"{'CPU ms/sample main+workers':>30}"
        + "".join(f"{r['main_cpu_ms']:>9.2f}+{r['worker_cpu_ms']:<6.2f}" for r in results)
    )
    print(f"{'load average (1 min)':>30}{os.getloadavg()[0]:>16.2f}")
    if args.decoded_cache_mb > 0:
        cached = [
            rate(args.dir, w, args.samples, args.batch_size, args.resolution, args.seed, args.decoded_cache_mb)
            for w in args.workers
        ]
        print(
            f"{f'decoded cache {args.decoded_cache_mb:g} MB: steady/s':>30}"
            + "".join(f"{r['steady']:>16.0f}" for r in cached)
        )
    prof = profile(args.dir, resolution=args.resolution, seed=args.seed)
    print("per sample, one process (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in prof.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
