"""`python -m evaluate flatten|fold|ablations|sweep|generalise|report ...`: the evaluation stage (docs/evaluate.md)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from collect.recording.sharding import launcher_overrides

EPILOG = (
    """examples:
  python -m evaluate flatten --policies rand,aep,oracle --trials 10
  python -m evaluate flatten --policies aep,lp0ap1 --trials 10 ckpt.lp0ap1=runs/train/.../best.ckpt
  python -m evaluate flatten --policies aep --trials 5 --threshold-px 45000 """
    """primitives.crumple_drops=2 policy.recovery=false
  python -m evaluate report runs/evaluate/flatten-...

Overrides are Hydra key=value pairs as for python -m collect (cell.*, primitives.*); policy.<key>=value applies
to each listed policy that has <key>; ckpt.<policy>=PATH gives a learned policy its checkpoint.
--video writes DIR/videos/<algorithm>/trial-<i>.mp4; --shards K runs the trials as K Hydra launcher jobs
(add hydra/launcher=submitit_slurm hydra.launcher.partition=... for SLURM)."""
)

ABLATIONS_EPILOG = """examples:
  python -m evaluate ablations ckpt.lp0ap1=runs/train/lp0ap1/checkpoints/best.ckpt --trials 10
  python -m evaluate ablations --policy aep --trials 10          # AEP's ablations: no checkpoint needed
  python -m evaluate ablations ckpt.lp0ap1=PATH --trials 10 --shards 4 hydra/launcher=submitit_slurm

Variants (one log directory each, paired trials): <policy> (full), <policy>-no_recovery (policy.recovery=false),
<policy>-no_recentering (policy.recenter=false), <policy>-no_shrinking (policy.shrink=false). table.md: the
paper's Table 3 layout, its LP0AP1 numbers beside ours, each ablation's paired differences from the full policy."""

SWEEP_EPILOG = """examples:
  python -m train -m optimizer.lr=1e-3,1e-4 data.path=data/lp0ap1     # writes multirun/train/<time>/<job>/
  python -m evaluate sweep multirun/train/<time> --policy lp0ap1 --trials 10

Every job of MULTIRUN_DIR with checkpoints/best.ckpt is evaluated (as <policy>-<job>) from the same seeded
crumples; table.md has one row per job with its overrides (.hydra/overrides.yaml) and names the best."""


FOLD_EPILOG = (
    """examples:
  python -m evaluate fold --policies fold_oracle,asm --trials 5
  python -m evaluate fold --policies asm,lp0lp1,a_asm --trials 5 ckpt.lp0lp1=runs/train/fold/.../best.ckpt """
    """ckpt.a_asm=runs/train/lp0ap1/.../best.ckpt

Folding trials start from the flat shirt at a seeded random rigid pose (A-ASM from the crumple) and end with the
policy's last fold; the GOAL is the cell's fold demonstration (DIR/goal.npz)."""
)

GENERALISE_EPILOG = """examples:
  python -m evaluate generalise --policies aep,oracle --starts 4
  python -m evaluate generalise --policies aep,oracle,lp0ap1 --garments seen,unseen --starts 4 ckpt.lp0ap1=PATH

Each garment of each set is a flattening evaluation in DIR/<set>/<garment>/ (resumable as evaluate flatten); DIR
gets results.csv (one row per trial), table.md / table.csv (policy x set x metric, and per family) and
coverage_by_set.png. Garments and sets: conf/generalise/garments.yaml or --sets FILE."""


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (`python -m evaluate flatten: error: ...`), exit 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="python -m evaluate",
        description="foldcell evaluation stage: the paper's flattening protocol (Table 1) on the cell.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    f = sub.add_parser(
        "flatten",
        help="run (or resume) a flattening evaluation of some policies into DIR",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    f.add_argument(
        "--policies", required=True, help="comma-separated policies (conf/policy/*.yaml), e.g. rand,aep,oracle"
    )
    _trial_options(f, "flatten-<policies>")
    f.add_argument(
        "--reference",
        default=None,
        metavar="NAME",
        help="the algorithm every other is compared with, trial by trial, in table.md "
        "(default: the first listed; kept on re-runs)",
    )
    a = sub.add_parser(
        "ablations",
        help="the paper's ablations (Table 3): a policy in full, without recovery, recentering and shrinking",
        epilog=ABLATIONS_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    a.add_argument(
        "--policy",
        default="lp0ap1",
        help="the policy to ablate (default: lp0ap1, which needs ckpt.lp0ap1=PATH; --policy aep needs no checkpoint)",
    )
    _trial_options(a, "ablations-<policy>")
    s = sub.add_parser(
        "sweep",
        help="evaluate every checkpoint of a Hydra training sweep (python -m train -m ...), one row per job",
        epilog=SWEEP_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument(
        "multirun",
        type=Path,
        metavar="MULTIRUN_DIR",
        help="the sweep's directory (MULTIRUN_DIR/<job>/checkpoints/best.ckpt)",
    )
    s.add_argument("--policy", required=True, help="the learned policy the sweep trained a model for, e.g. lp0ap1")
    _trial_options(s, "sweep-<policy>-<sweep>")
    fo = sub.add_parser(
        "fold",
        help="run (or resume) a folding evaluation (Table 2) of some policies into DIR",
        epilog=FOLD_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fo.add_argument(
        "--policies", required=True, help="comma-separated folding policies, e.g. fold_oracle,asm,lp0lp1,a_asm"
    )
    _trial_options(fo, "fold-<policies>", trials=5, threshold=False)
    fo.add_argument(
        "--demo",
        type=Path,
        default=None,
        help="a recorded fold demonstration (.npz) as the GOAL (default: the sim cell records one)",
    )
    g = sub.add_parser(
        "generalise",
        help="flattening on seen and unseen garments (conf/generalise/garments.yaml): peak, final and AUC coverage",
        epilog=GENERALISE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g.add_argument("--policies", required=True, help="comma-separated flattening policies, e.g. aep,oracle,lp0ap1")
    g.add_argument("--garments", default="seen,unseen", help="comma-separated garment sets (default: seen,unseen)")
    g.add_argument("--starts", type=int, default=4, help="seeded start states per garment, one trial each (default 4)")
    g.add_argument(
        "--sets", type=Path, default=None, help="the garment sets file (default: conf/generalise/garments.yaml)"
    )
    g.add_argument("--max-actions", type=int, default=100, help="the action budget per trial (default 100)")
    g.add_argument(
        "--threshold-px", type=int, default=None, metavar="N", help="stop at coverage_px >= N instead of 96%% coverage"
    )
    g.add_argument("--seed", type=int, default=0, help="trial i starts from the crumple of (split, seed, i)")
    _split_options(g, "test", "the reported tables")
    g.add_argument("--workers", type=int, default=None, help="parallel processes (default: cores)")
    g.add_argument(
        "--out", type=Path, default=None, help="the run's directory (default: runs/evaluate/generalise-<policies>)"
    )
    g.add_argument(
        "--shards",
        type=int,
        default=None,
        metavar="K",
        help="run each garment's trials as K Hydra launcher jobs (hydra/launcher=submitit_slurm on SLURM)",
    )
    d = sub.add_parser(
        "drop-fit", help="fit DROP's drop threshold by Q-iteration from logged pick-and-places and drops"
    )
    d.add_argument(
        "logs",
        nargs="+",
        type=Path,
        help="episode logs or directories of them (e.g. an evaluation's logs/lp0ap1 and logs/com_drop)",
    )
    d.add_argument(
        "--pnp-policy", default="lp0ap1", help="whose pick-and-places model the pick-and-place action (default: lp0ap1)"
    )
    d.add_argument("--goal", type=float, default=0.96, help="the coverage threshold C (default: 0.96)")
    d.add_argument(
        "--out", type=Path, default=Path("runs/evaluate/drop-fit"), help="where drop_fit.json and drop_fit.png go"
    )
    c = sub.add_parser(
        "calibrate",
        help="measure candidate cell configurations on the paper's baseline rows (crumple, RAND, AEP, ORACLE)",
        description="cell.*/primitives.* overrides after the options (key=a,b sweeps) "
        "lay a grid over each configuration: "
        "one candidate per point, named <config>+<key>=<value>...",
    )
    c.add_argument("--configs", default=None, help="comma-separated names from conf/calibration/*.yaml (default: all)")
    c.add_argument("--crumples", type=int, default=30, help="seeded crumples for the crumple statistics (default 30)")
    c.add_argument("--trials", type=int, default=10, help="flattening trials per baseline (default 10)")
    c.add_argument("--max-actions", type=int, default=100)
    c.add_argument("--seed", type=int, default=0)
    _split_options(c, "val", "the cloth is tuned on it", overlap=False)
    c.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    c.add_argument("--out", type=Path, default=Path("runs/evaluate/calibration"))
    c.add_argument("--crumples-only", action="store_true", help="the crumple statistics alone, no flattening rows")
    c.add_argument(
        "--against",
        type=Path,
        default=None,
        metavar="REF",
        help="a candidate's directory from an earlier run (DIR/<config>): "
        "report each candidate's paired differences from it",
    )
    pp = sub.add_parser(
        "paper",
        help="the paper's experiments from nothing: data, labels, DAgger, every model, DROP, Tables 1-3 "
        "(resumable by stage)",
    )
    pp.add_argument(
        "--profile",
        default="smoke",
        help="conf/paper/<profile>.yaml: smoke (minutes, tests the chain), cpu, paper (GPU)",
    )
    pp.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    _split_options(pp, "test", "its tables; data and models always come from train", overlap=False)
    pp.add_argument("--out", type=Path, default=None, help="default: runs/paper-<profile>")
    r = sub.add_parser(
        "report", help="rebuild DIR's results.csv/.parquet, table.md/.csv, summary.json and plots from its logs"
    )
    r.add_argument("dir", type=Path)
    r.add_argument(
        "--video", action="store_true", help="also write DIR/videos/<algorithm>/trial-<i>.mp4 of each trial missing one"
    )
    return parser


def _split_options(p: argparse.ArgumentParser, default: str, what: str, overlap: bool = True) -> None:
    p.add_argument(
        "--split", default=default, help=f"the trials' start states: train, val or test (default {default}: {what})"
    )
    if overlap:
        p.add_argument(
            "--allow-overlap",
            action="store_true",
            help="evaluate a checkpoint on the split it was trained on (a deliberate experiment: its rows are marked)",
        )


def _scale_out(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--video",
        action="store_true",
        help="write DIR/videos/<algorithm>/trial-<i>.mp4 of each trial (2 fps, action and coverage drawn)",
    )
    p.add_argument(
        "--shards",
        type=int,
        default=None,
        metavar="K",
        help="run the trials as K Hydra launcher jobs (trial i in shard i %% K) into DIR; "
        "with hydra/launcher=submitit_slurm on SLURM",
    )


def _trial_options(p: argparse.ArgumentParser, out: str, trials: int = 10, threshold: bool = True) -> None:
    """The options every evaluation shares (folding: no coverage threshold, its policies end it)."""
    p.add_argument("--trials", type=int, default=trials, help=f"trials per policy or variant (the paper: {trials})")
    p.add_argument(
        "--max-actions",
        type=int,
        default=100,
        help="actions per trial at most (the paper: 100; folding policies stop after their folds)",
    )
    if threshold:
        p.add_argument(
            "--threshold-px",
            type=int,
            default=None,
            metavar="N",
            help="stop at coverage_px >= N mask pixels (the paper's code: 45000) instead of 96%% of the flat shirt",
        )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="trial i starts from the crumple (folding: the flat pose) of (split, seed, i)",
    )
    _split_options(p, "test", "the reported tables")
    p.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: cores; with --shards, per shard)"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"evaluation directory (default: runs/evaluate/{out}-<hash of the settings>)",
    )
    _scale_out(p)


OUTPUTS = "results.csv, results.parquet, table.md, table.csv, summary.json"


def _print_end(figures: dict) -> None:
    """The end of every run and report: a line per algorithm, its performance, the unreadable trials (stderr)."""
    print("\nsummary:")
    for line in figures["summary"]:
        print(f"  {line}")
    print("performance (per action, mean over the trials; policy: its deciding time, policy.act):")
    for line in figures["performance"]:
        print(f"  {line}")
    for line in figures["unreadable"]:
        print(line, file=sys.stderr)


def _refuse_non_overrides(parser: argparse.ArgumentParser, command: str, extra: list[str], expected: str) -> None:
    """What argparse left over must be key=value overrides; anything else is named and refused."""
    bad = [e for e in extra if e.startswith("-") or "=" not in e]
    if bad:
        parser.error(f"{command}: unrecognized {bad[0]!r}; expected options (--help) or {expected}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from evaluate.running.settings import EvaluationError  # at call time: keeps cv2, gymnasium, mcap out of start-up

    try:
        if args.command == "drop-fit":
            if extra:
                parser.error(f"drop-fit: unexpected {' '.join(extra)}")
            from evaluate.experiments.drop import write_fit  # at call time: keeps gymnasium out of start-up

            try:
                r = write_fit(args.out, args.logs, args.pnp_policy, args.goal)
            except ValueError as err:
                print(f"error: {err}", file=sys.stderr)
                return 1
            print(
                f"DROP: drop below {r['threshold']:.1%}, {r['pnp_policy']} above "
                f"({r['pnp_transitions']} pick-and-places, "
                f"{r['drops']} drops from {len(r['logs'])} logs; the paper: 45 %) "
                f"-> {args.out / 'drop_fit.json'}, drop_fit.png"
            )
            print(f"run it: python -m evaluate flatten --policies drop {r['override']} ckpt.drop=PATH")
            return 0
        if args.command == "paper":
            if extra:
                parser.error(f"paper: unexpected {' '.join(extra)}; a profile (conf/paper/*.yaml) sets every size")
            from evaluate.experiments.paper_pipeline import (
                run_paper,  # at call time: keeps cv2, gymnasium, mcap out of start-up
            )

            r = run_paper(args.out or Path("runs") / f"paper-{args.profile}", args.profile, args.workers, args.split)
            print(Path(r["paper"]).read_text(), end="")
            print(f"-> {r['paper']} ({sum(r['stages'].values()):.0f} s in all)")
            return 0
        if args.command == "calibrate":
            _refuse_non_overrides(parser, "calibrate", extra, "a grid of cell.*/primitives.* overrides")
            from evaluate.experiments.calibrate import (
                calibrate,  # at call time: keeps cv2, gymnasium, mcap out of start-up
            )

            names = [n.strip() for n in args.configs.split(",")] if args.configs else None
            r = calibrate(
                args.out,
                names,
                args.crumples,
                args.trials,
                args.max_actions,
                args.seed,
                args.workers,
                extra,
                args.crumples_only,
                args.against,
                args.split,
            )
            print(r["table"], end="")
            print(f"{args.out}: calibration.md, calibration.json, crumples.png")
            return 0
        if args.command == "generalise":
            _refuse_non_overrides(parser, "generalise", extra, "Hydra key=value overrides")
            launcher, extra = launcher_overrides(extra)
            from evaluate.experiments.generalise import (  # at call time: keeps cv2, gymnasium, mcap out of start-up
                generalise_settings,
                run_generalise,
            )

            identity, evaluations = generalise_settings(
                args.policies,
                args.garments,
                args.starts,
                args.max_actions,
                args.seed,
                args.threshold_px,
                extra,
                args.split,
                args.allow_overlap,
                args.sets,
            )
            out = args.out or Path("runs") / "evaluate" / f"generalise-{'+'.join(identity['policies'])}"
            command = ["python", "-m", "evaluate", *argv]
            r = run_generalise(identity, evaluations, out, args.workers, command, args.shards, launcher)
            print(r["table"], end="")
            print(
                f"{out}: {r['rows']} trials ({r['new']} run now) -> results.csv, table.md, table.csv; plot: {r['plot']}"
            )
            return 0
        if args.command == "report":
            if extra:
                parser.error(f"report: unexpected {' '.join(extra)}; expected only the evaluation directory")
            from evaluate.experiments.generalise import is_generalise_dir, write_generalise_outputs

            if is_generalise_dir(args.dir):
                r = write_generalise_outputs(args.dir)
                print(r["table"], end="")
                print(f"{args.dir}: {r['rows']} trials -> results.csv, table.md, table.csv; plot: {r['plot']}")
                return 0
            from evaluate.reporting.report import (
                write_outputs,  # at call time: keeps cv2, gymnasium, mcap out of start-up
            )

            figures = write_outputs(args.dir, video=args.video)
            print(figures["table"], end="")
            _print_end(figures)
            print(
                f"{args.dir}: {figures['rows']} trials -> {OUTPUTS}; plots: {figures['plot']}"
                + (f"; videos: {figures['videos']}" if "videos" in figures else "")
            )
            return 0

        _refuse_non_overrides(parser, args.command, extra, "Hydra key=value overrides")
        from evaluate.running.run import run_evaluation  # at call time: keeps cv2, gymnasium, mcap out of start-up
        from evaluate.running.settings import parse_settings  # at call time: keeps cv2, gymnasium, mcap out of start-up

        threshold = getattr(args, "threshold_px", None)
        launcher, extra = launcher_overrides(extra)
        if args.command == "ablations":
            from evaluate.experiments.ablations import (
                ablation_settings,  # at call time: keeps cv2, gymnasium, mcap out of start-up
            )

            settings = ablation_settings(
                args.policy, args.trials, args.max_actions, args.seed, threshold, extra, args.split, args.allow_overlap
            )
        elif args.command == "sweep":
            from evaluate.experiments.sweep import (
                sweep_settings,  # at call time: keeps cv2, gymnasium, mcap out of start-up
            )

            settings = sweep_settings(
                args.multirun,
                args.policy,
                args.trials,
                args.max_actions,
                args.seed,
                threshold,
                extra,
                args.split,
                args.allow_overlap,
            )
        else:
            settings = parse_settings(
                args.policies,
                args.trials,
                args.max_actions,
                args.seed,
                threshold,
                extra,
                task=args.command,
                split=args.split,
                allow_overlap=args.allow_overlap,
            )
            settings.reference = getattr(args, "reference", None)
        figures = run_evaluation(
            settings,
            args.out,
            args.workers,
            ["python", "-m", "evaluate", *argv],
            getattr(args, "demo", None),
            video=args.video,
            shards=args.shards,
            launcher=launcher,
        )
        print(figures["table"], end="")
        _print_end(figures)
        out = figures["out"]
        print(
            f"{out}: {figures['rows']} trials ({figures['new']} run now, in {figures['seconds']:.1f} s) -> "
            f"{OUTPUTS}; plots: {figures['plot']}" + (f"; videos: {figures['videos']}" if "videos" in figures else "")
        )
        return 0
    except EvaluationError as err:
        print(f"error: {err}", file=sys.stderr)
        return err.exit_code
    except (
        OSError
    ) as err:  # a write of this process (run.json, the results) failed; the trials' own writes say so themselves
        from collect.recording.run_dir import write_problem  # at call time: keeps cv2, gymnasium, mcap out of start-up

        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        print(
            f"error: {where}{write_problem(err)}; "
            "complete trials are kept: fix that and re-run the same command to resume",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
