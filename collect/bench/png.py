"""`python -m collect.bench.png LOG_OR_RUN...`: how the logs' PNG settings trade bytes for speed.

The RGB observations of the given episode logs (files, or run directories' `episodes/*.mcap`) are
decoded to pixels, then encoded with each candidate setting and decoded again, all in this one
process and one thread, the settings alternated over several rounds: bytes per image, encode and
decode milliseconds (medians of the rounds, CPU time), each beside the logs' setting
(`collect.recording.log.PNG_PARAMS`). Every candidate is lossless; the bench checks the pixels.
Decoding is what a training loader pays per sample, encoding what collection pays per step.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from collect.recording.log import PNG_PARAMS, LogError, decode_png, read_episode

_Z = cv2.IMWRITE_PNG_COMPRESSION
_F = cv2.IMWRITE_PNG_FILTER
CANDIDATES = {
    "logs (zlib 1, no filter)": PNG_PARAMS,
    "zlib 1, adaptive filters (libpng default)": [_Z, 1],
    "zlib 1, sub filter": [_Z, 1, _F, cv2.IMWRITE_PNG_FILTER_SUB],
    "zlib 1, up filter": [_Z, 1, _F, cv2.IMWRITE_PNG_FILTER_UP],
    "zlib 6, adaptive filters": [_Z, 6],
}


def episode_logs(paths: list[Path]) -> list[Path]:
    logs = []
    for p in paths:
        found = sorted((p / "episodes").glob("*.mcap")) if p.is_dir() else [p]
        if not found:
            raise LogError(f"{p}: a run directory with no episodes/*.mcap")
        logs += found
    return logs


def observations(paths: list[Path], limit: int) -> list[np.ndarray]:
    """Up to `limit` RGB observations (o_t of each step, in order) of the logs."""
    images = []
    for log in episode_logs(paths):
        for step in read_episode(log, salvage=False).steps:
            images.append(decode_png(step.observation.rgb_png, f"{log}: observation {step.index}"))
            if len(images) == limit:
                return images
    if not images:
        raise LogError(f"{', '.join(map(str, paths))}: no observations")
    return images


def _cpu_ms(fn, items) -> float:
    t = time.process_time()
    for x in items:
        fn(x)
    return (time.process_time() - t) * 1e3 / len(items)


def run(images: list[np.ndarray], rounds: int = 5) -> dict:
    cv2.setNumThreads(1)
    encoded = {}
    for name, params in CANDIDATES.items():
        encoded[name] = [cv2.imencode(".png", im, params)[1] for im in images]
        for im, png in zip(images, encoded[name]):
            if not np.array_equal(cv2.imdecode(png, cv2.IMREAD_COLOR), im):
                raise RuntimeError(f"{name}: PNG round trip changed the pixels")
    enc = {name: [] for name in CANDIDATES}
    dec = {name: [] for name in CANDIDATES}
    for r in range(rounds):
        order = list(CANDIDATES) if r % 2 == 0 else list(CANDIDATES)[::-1]
        for name in order:
            params = CANDIDATES[name]
            enc[name].append(_cpu_ms(lambda im, p=params: cv2.imencode(".png", im, p), images))
            dec[name].append(_cpu_ms(lambda png: cv2.imdecode(png, cv2.IMREAD_COLOR_RGB), encoded[name]))
    h, w = images[0].shape[:2]
    return {
        "images": len(images),
        "size": f"{w}x{h}",
        "rounds": rounds,
        "settings": {
            name: {
                "kb": float(np.mean([len(p) for p in encoded[name]])) / 1e3,
                "encode_ms": float(np.median(enc[name])),
                "decode_ms": float(np.median(dec[name])),
            }
            for name in CANDIDATES
        },
    }


def format_run(r: dict) -> str:
    logs = r["settings"][next(iter(CANDIDATES))]
    lines = [
        f"{r['images']} RGB observations at {r['size']}, medians of {r['rounds']} alternated rounds, CPU ms, 1 thread",
        f"{'setting':<44} {'kB':>6} {'encode':>7} {'decode':>7}  vs the logs' setting: bytes, encode, decode",
    ]
    for name, s in r["settings"].items():
        ratios = (s[k] / logs[k] for k in ("kb", "encode_ms", "decode_ms"))
        lines.append(
            f"{name:<44} {s['kb']:6.1f} {s['encode_ms']:7.2f} {s['decode_ms']:7.2f}  "
            + " ".join(f"{x:.2f}x" for x in ratios)
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m collect.bench.png", description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", type=Path, help="episode logs (.mcap) or run directories")
    p.add_argument("--images", type=int, default=100, help="observations to use (default 100)")
    p.add_argument("--rounds", type=int, default=5, help="alternated timing rounds (default 5)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = p.parse_args(argv)
    for flag, value in (("--images", args.images), ("--rounds", args.rounds)):
        if value < 1:
            p.error(f"{flag}={value}: expected at least 1")
    try:
        images = observations(args.paths, args.images)
    except (LogError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    r = run(images, args.rounds)
    print(format_run(r))
    if args.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
