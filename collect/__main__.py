"""`python -m collect <policy|command> [options] [key=value Hydra overrides]`."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from omegaconf import OmegaConf

from collect.bench.sim import (
    format_bench,
    format_collect_bench,
    format_family_bench,
    format_ratios,
    run_bench,
    run_collect_bench,
    run_family_bench,
)
from collect.cell.config import PrimitiveConfig
from collect.compose import compose, hydra_error_line, policy_class, policy_names
from collect.interfaces.live import serve
from collect.recording.demo import run_demo
from collect.recording.sharding import launcher_overrides
from collect.recording.splits import SplitError, check_split
from collect.recording.workers import root_cause

COMMANDS = {
    "inspect": "print a run directory's episodes, transitions, coverage statistics and crashed files",
    "demo": "crumple the simulated shirt, flatten it with the analytic edge pull, write a before/after image",
    "bench": "print wall-clock figures of the simulated cell (pick-and-place, crumple, render)",
    "calibrate-camera": "the real cell's calibration file from ChArUco images (see calibrate-camera --help)",
}


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (`python -m collect: error: ...`), exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    policies = policy_names()
    parser = _Parser(
        prog="python -m collect",
        description="foldcell collection stage.\n\nCollect N transitions with a policy:\n"
        "  python -m collect <policy> --n N [options] [overrides]\n"
        f"  policies: {', '.join(policies)}  (conf/policy/*.yaml)\n\nOther commands:\n"
        + "\n".join(f"  {k:8s} {v}" for k, v in COMMANDS.items())
        + "\n\nOverrides are Hydra key=value pairs, e.g. cell.garment.color=red policy.recovery=false "
        "primitives.crumple_drops=3",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("command", choices=sorted(COMMANDS) + policies, metavar="policy|command")
    parser.add_argument("args", nargs="*", help="Hydra overrides key=value (inspect: the run directory)")
    parser.add_argument("--n", type=int, default=None, help="transitions to collect (required for a policy)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: resume the latest unfinished runs/<policy>-* of the same config, "
        "else a new runs/<policy>-<time>)",
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes (default: cores)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--split", default="train", help="the start states' split: train (default: what models learn from), val or test"
    )
    parser.add_argument(
        "--reset-every", type=int, default=100, help="crumple (start a new episode) after this many actions"
    )
    parser.add_argument("--max-actions", type=int, default=None, help="cap on actions per episode")
    parser.add_argument(
        "--stop-at-flat",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="end an episode when the policy reaches 96%% coverage",
    )
    parser.add_argument(
        "--shards",
        type=int,
        default=None,
        metavar="K",
        help="run the episodes as K jobs of Hydra's launcher (e.g. hydra/launcher=submitit_slurm "
        "hydra.launcher.partition=...; default: one after the other here), --workers processes each; "
        "the same episodes, byte for byte (docs/cluster.md)",
    )
    parser.add_argument("--ckpt", type=Path, default=None, help="checkpoint of a learned policy")
    parser.add_argument("--crumples", type=int, default=5, help="bench: crumple resets to time")
    parser.add_argument(
        "--collect",
        type=int,
        default=0,
        metavar="N",
        help="bench: also time a RAND collection of N transitions with 1 and 2 workers",
    )
    parser.add_argument(
        "--families",
        default=None,
        metavar="LIST",
        help="bench: time each garment family (comma-separated, or all) beside the default shirt in the same run",
    )
    parser.add_argument("--json", action="store_true", help="bench/inspect: print the figures as JSON too")
    parser.add_argument(
        "--against",
        metavar="CELL",
        help="bench: also time cell=CELL (e.g. sim_fast), with the same overrides, "
        "in the same run and print the ratios",
    )
    parser.add_argument(
        "--live",
        type=int,
        nargs="?",
        const=8765,
        default=None,
        metavar="PORT",
        help="serve the running collection to the Foxglove app on ws://127.0.0.1:PORT (default 8765; 0: a free port): "
        "each worker's observation, action and coverage. Give it after the overrides, or as --live=PORT",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["calibrate-camera"]:  # its own options (docs/real-cell.md)
        from collect.cell.real.calibration import (  # at call time: keeps the real cell out of start-up
            calibrate_camera_main,
        )

        return calibrate_camera_main(argv[1:])
    parser = build_parser()
    args = parser.parse_intermixed_args(argv)
    if args.command == "inspect":
        if len(args.args) != 1:
            parser.error("inspect: expected one run directory, e.g. python -m collect inspect runs/rand-...")
        from collect.recording.inspection import (  # at call time: keeps mcap out of start-up
            format_inspection,
            inspect_run,
        )

        report = inspect_run(Path(args.args[0]))
        print(format_inspection(report))
        if args.json:
            print(json.dumps(report, default=str))
        return 0

    bad = [o for o in args.args if "=" not in o]
    if bad:
        parser.error(f"override(s) {bad}: expected key=value, e.g. cell.garment.color=red")
    for name in ("workers", "reset_every", "crumples"):
        if getattr(args, name) <= 0:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)}: expected a positive integer")
    if args.max_actions is not None and args.max_actions <= 0:
        parser.error(f"--max-actions={args.max_actions}: expected a positive integer")
    try:
        check_split(args.split)
    except SplitError as err:
        parser.error(str(err))

    from hydra.utils import instantiate  # at call time: keeps hydra out of start-up

    launcher, overrides = launcher_overrides(list(args.args))
    if launcher and args.shards is None:
        parser.error(f"{' '.join(launcher)}: Hydra launcher settings are for --shards K")
    if args.shards is not None and args.shards <= 0:
        parser.error(f"--shards={args.shards}: expected a positive number of launcher jobs")
    args.launcher = launcher
    if args.command in policy_names():
        overrides.insert(0, f"policy={args.command}")
    try:
        cfg = compose(overrides)
    except Exception as err:  # Hydra's: an unknown key, an unknown config (policy=...), a malformed override
        parser.exit(2, f"error: {_override_error(err)}\n")
    unknown = sorted(set(cfg) - {"cell", "primitives", "policy", "seed"})
    if unknown:
        parser.exit(
            2,
            f"error: +{unknown[0]}: unknown key(s) {unknown}; overrides set keys under cell., "
            "primitives. and policy. only\n",
        )

    if args.command in policy_names():
        return _collect(parser, args, cfg)

    try:
        cell = instantiate(cfg.cell)
        prim_cfg = PrimitiveConfig(**cfg.primitives)
    except Exception as err:  # a bad cell or primitives value: the root cause names it
        parser.exit(1, f"error: {root_cause(err)}\n")
    try:
        if args.command == "demo":
            out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
            summary = run_demo(cell, prim_cfg, args.seed, args.max_actions or 40, out)
            cov = summary["coverage"]
            print(f"coverage {cov[0]:.1%} after crumple -> {cov[-1]:.1%} after {summary['actions']} edge-pull actions")
            print(f"wrote {out / 'before_after.png'} and {out / 'summary.json'}")
        elif args.command == "bench":
            figures = run_bench(cell, prim_cfg, crumples=args.crumples)
            print(format_bench(figures))
            if args.against:
                try:
                    other_cfg = compose([*overrides, f"cell={args.against}"])
                    other = instantiate(other_cfg.cell)
                except Exception as err:  # noqa: BLE001 - an unknown cell config: Hydra names it
                    parser.exit(2, f"error: --against {args.against}: {_override_error(err)}\n")
                with other:
                    figures["against"] = run_bench(
                        other, PrimitiveConfig(**other_cfg.primitives), crumples=args.crumples
                    )
                print(f"\nagainst cell={args.against}:")
                print(format_bench(figures["against"]))
                print(format_ratios(figures, figures["against"], args.against))
            if args.families:
                from collect.cell.garment import FAMILIES  # at call time: keeps the meshing out of start-up

                names = list(FAMILIES) if args.families == "all" else [f.strip() for f in args.families.split(",")]
                unknown = [f for f in names if f not in FAMILIES]
                if unknown:
                    parser.exit(
                        2, f"error: --families: {unknown[0]!r} is not a family; expected some of {list(FAMILIES)}\n"
                    )

                def family_cell(family, overrides=overrides):
                    return instantiate(compose([*overrides, f"garment={family}"]).cell)

                figures["families"] = run_family_bench(family_cell, names, prim_cfg, crumples=args.crumples)
                print(format_family_bench(figures["families"]))
            if args.collect:
                figures["collect"] = run_collect_bench(_spec(args, cfg, n=args.collect), args.collect)
                print(format_collect_bench(figures["collect"]))
            if args.json:
                print(json.dumps(figures))
    finally:
        cell.close()
    return 0


def _spec(args, cfg, n: int, policy_cfg: dict | None = None):
    from collect.recording.run_dir import RunSpec  # at call time: keeps mcap out of start-up

    return RunSpec(
        policy=policy_cfg or OmegaConf.to_container(cfg.policy, resolve=True),
        cell=OmegaConf.to_container(cfg.cell, resolve=True),
        primitives=OmegaConf.to_container(cfg.primitives, resolve=True),
        n=n,
        seed=args.seed,
        episode_length=min(args.reset_every, args.max_actions or args.reset_every),
        stop_at_flat=args.stop_at_flat,
        split=args.split,
    )


def _collect(parser, args, cfg) -> int:
    from collect.recording.collector import MAX_TRANSITIONS, collect  # at call time: keeps mcap out of start-up
    from collect.recording.run_dir import CollectError, find_resumable  # at call time: keeps mcap out of start-up

    if args.n is None:
        parser.error(f"{args.command}: --n is required (transitions to collect)")
    if args.n <= 0:
        parser.error(f"--n={args.n}: expected a positive number of transitions")
    if args.n > MAX_TRANSITIONS:
        parser.error(
            f"--n={args.n}: expected at most {MAX_TRANSITIONS:,} transitions in one run; collect more in several runs"
        )
    policy_cfg = OmegaConf.to_container(cfg.policy, resolve=True)
    if args.ckpt is not None:
        if "ckpt" not in policy_cfg:
            parser.error(f"policy {args.command!r} takes no checkpoint (--ckpt is for learned policies)")
        policy_cfg["ckpt"] = str(args.ckpt)
    if policy_cfg.get("ckpt") == "???":
        parser.error(
            f"{args.command}: --ckpt PATH is required (the checkpoint of a training run of this policy's model)"
        )

    interactive = getattr(policy_class(policy_cfg["_target_"]), "interactive", False)
    if interactive and args.shards is not None:
        parser.error(f"{args.command}: one person at one page; --shards is for policies that run unattended")
    if interactive and args.workers != 1:  # a person at a page
        print(
            f"note: {args.command}: one person at one page: collecting with --workers 1 (not {args.workers})",
            file=sys.stderr,
        )
        args.workers = 1
    spec = _spec(args, cfg, args.n, policy_cfg)
    out = (
        args.out
        or find_resumable(Path("runs"), args.command, spec)
        or Path("runs") / f"{args.command}-{time.strftime('%Y%m%d-%H%M%S')}"
    )

    def announce(
        run_dir: Path,
    ) -> None:  # once the checkpoint and config are accepted: a refusal prints no run directory
        print(f"run directory: {run_dir}", flush=True)
        if args.live is not None:
            serve(args.live, args.workers)  # the Foxglove WebSocket server, until this process ends

    try:
        figures = collect(
            spec,
            out,
            workers=args.workers,
            label=args.command,
            announce=announce,
            shards=args.shards,
            launcher=args.launcher,
        )
    except CollectError as err:
        code = getattr(err, "exit_code", 1)  # a Stopped run: 130 (SIGINT) or 143 (SIGTERM), its line says so
        print(str(err) if code != 1 else f"error: {err}", file=sys.stderr)
        return code
    how = (
        f"in {figures['shards']} shard(s) of {figures['workers']} worker(s), {figures['rounds']} round(s)"
        if figures.get("shards")
        else f"with {figures['workers']} worker(s), log writing {figures['log_fraction']:.1%} of collection time"
    )
    print(
        f"{figures['transitions']} transitions in {figures['episodes']} episodes in {out}; "
        f"this session: {figures['new_transitions']} new at {figures['transitions_per_second']:.2f} transitions/s "
        + how
    )
    return 0


def _override_error(err: BaseException) -> str:
    return hydra_error_line(err, "the keys are those of conf/: cell.*, primitives.*, policy.*")


if __name__ == "__main__":
    sys.exit(main())
