"""`python -m collect <command> [options] [key=value Hydra overrides]`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

COMMANDS = {
    "demo": "crumple the simulated shirt, flatten it with the analytic edge pull, write a before/after image",
    "bench": "print wall-clock figures of the simulated cell (pick-and-place, crumple, render)",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m collect",
        description="foldcell collection stage. Commands:\n"
        + "\n".join(f"  {k:8s} {v}" for k, v in COMMANDS.items())
        + "\nAppend Hydra overrides for the cell, e.g. cell.garment.color=red primitives.crumple_drops=3",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=sorted(COMMANDS))
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, key=value")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="demo output directory (default runs/demo-<time>)")
    parser.add_argument("--max-actions", type=int, default=40, help="demo: actions at most")
    parser.add_argument("--crumples", type=int, default=5, help="bench: crumple resets to time")
    parser.add_argument("--json", action="store_true", help="bench: print the figures as JSON too")
    args = parser.parse_intermixed_args(argv)

    bad = [o for o in args.overrides if "=" not in o]
    if bad:
        parser.error(f"override(s) {bad}: expected key=value, e.g. cell.garment.color=red")
    if args.max_actions <= 0:
        parser.error(f"--max-actions={args.max_actions}: expected a positive integer")
    if args.crumples <= 0:
        parser.error(f"--crumples={args.crumples}: expected a positive integer")

    from hydra.utils import instantiate

    from collect.config import PrimitiveConfig, compose

    cfg = compose(args.overrides)
    cell = instantiate(cfg.cell)
    prim_cfg = PrimitiveConfig(**cfg.primitives)
    try:
        if args.command == "demo":
            from collect.demo import run_demo

            out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
            summary = run_demo(cell, prim_cfg, args.seed, args.max_actions, out)
            cov = summary["coverage"]
            print(f"coverage {cov[0]:.1%} after crumple -> {cov[-1]:.1%} after {summary['actions']} edge-pull actions")
            print(f"wrote {out / 'before_after.png'} and {out / 'summary.json'}")
        elif args.command == "bench":
            from collect.bench import format_bench, run_bench

            figures = run_bench(cell, prim_cfg, crumples=args.crumples)
            print(format_bench(figures))
            if args.json:
                print(json.dumps(figures))
    finally:
        cell.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
