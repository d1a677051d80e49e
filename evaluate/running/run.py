"""`python -m evaluate flatten|fold|ablations|sweep`: an evaluation of policies on the cell, run (or resumed) into DIR.

DIR/run.json is the evaluation's identity: the protocol (trials, seed, max actions, the stop
rule, the cell and primitives configs) and each algorithm's composed policy config. Re-running a
command on its DIR resumes it; a DIR of another protocol, or of the same algorithm with another
config, is refused; an algorithm new to DIR is added to it (same protocol, so its rows pair with
the others'). Results are always rebuilt from the logs (`evaluate.reporting.report.write_outputs`), so a
resumed run and `python -m evaluate report DIR` write the same results.csv.

With `shards=K` the trials run as K jobs of Hydra's launcher (`evaluate.running.shard`; SLURM through
`hydra/launcher=submitit_slurm`): this process checks the settings, writes run.json and prepares
every log directory once, launches the shards and waits for them, then writes the results.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import sys
import time
from pathlib import Path

from collect import __version__
from collect.compose import current_targets
from collect.policies.folding import FoldDemonstration, FoldError
from collect.recording.collector import build_cell_and_policy
from collect.recording.files import temporary_for, write_atomic
from collect.recording.log import git_commit, git_dirty
from collect.recording.run_dir import CollectError
from evaluate.experiments.fold import ensure_goal
from evaluate.reporting.report import write_outputs
from evaluate.reporting.results import RUN_FILE
from evaluate.running.settings import (
    LOGS_DIR,
    EvaluationError,
    Settings,
    UsageError,
    differences,
)
from evaluate.running.trials import Job, run_trials


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
    }


def _check_existing(out: Path, settings: Settings) -> dict | None:
    """DIR's run.json if it is this evaluation's (None for a new DIR); UsageError otherwise."""
    path = out / RUN_FILE
    expected = (
        f"expected a new path, an empty directory or an evaluation directory (with {RUN_FILE}); it was left as it is"
    )
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out={out}: exists and is not a directory; {expected}")
    if not path.exists():
        if (out / LOGS_DIR).exists():
            raise UsageError(
                f"--out={out}: holds {LOGS_DIR}/ but no {RUN_FILE}; "
                "refusing to mix with an unknown run, choose another --out"
            )
        ours = {".lock", temporary_for(Path(RUN_FILE)).name}  # what an evaluation stopped before its run.json leaves
        foreign = sorted(p.name for p in out.iterdir() if p.name not in ours) if out.is_dir() else []
        if foreign:
            raise UsageError(
                f"--out={out}: holds files that are not an evaluation's (no {RUN_FILE}; e.g. {foreign[0]}); {expected}"
            )
        return None
    try:
        on_disk = json.loads(path.read_text())
    except ValueError as err:
        raise UsageError(f"--out={out}: its {RUN_FILE} is unreadable ({err}); choose another --out") from None
    if not isinstance(on_disk, dict) or on_disk.get("evaluation") != settings.kind or "protocol" not in on_disk:
        raise UsageError(f"--out={out}: its {RUN_FILE} is not a {settings.kind} evaluation's; choose another --out")
    diff = differences(current_targets(on_disk["protocol"]), settings.protocol())  # old module paths as today's
    for alg in settings.algorithms:
        if alg.name in on_disk.get("algorithms", {}):
            old_policy = current_targets(on_disk["algorithms"][alg.name]["policy"])
            diff += differences(old_policy, alg.policy, f"{alg.name}.policy.")
            diff += _checkpoint_changed(alg, on_disk["algorithms"][alg.name].get("checkpoint"))
    if diff:
        raise UsageError(
            f"--out={out} holds another evaluation (its {RUN_FILE} differs: "
            + "; ".join(diff[:6])
            + "); choose another --out, or repeat its own command to resume it"
        )
    return on_disk


def _checkpoint_changed(alg, recorded: dict | None) -> list[str]:
    """The checkpoint file's sha256 on disk vs now, where it changed: a model retrained at the same
    path is another config, whose trials must not be mixed with the kept ones."""
    now = (alg.checkpoint or {}).get("file_sha256")
    then = (recorded or {}).get("file_sha256")
    if not now or not then or now == then:
        return []
    return [f"{alg.name}.checkpoint ({alg.policy.get('ckpt')}): file sha256 {then[:12]} on disk vs {now[:12]} now"]


def _validate(settings: Settings, jobs: list[Job]) -> None:
    """Build each algorithm's cell and policy that still has trials to run: a bad value or
    checkpoint is refused by name before anything is written."""
    for job in jobs:
        if not job.missing(settings.trials):
            continue
        try:
            cell, _ = build_cell_and_policy(job.spec.to_dict())
        except CollectError as err:
            raise UsageError(f"{job.name}: {err}") from None
        flat_px = cell.perception.flat_px
        cell.close()
        if settings.rule.rule == "px" and settings.rule.value > flat_px:
            print(
                f"note: this cell's flat shirt is {flat_px:,.0f} px: {settings.rule.label} is never met",
                file=sys.stderr,
            )


def _lock(out: Path):
    f = open(out / ".lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise EvaluationError(f"{out}: another evaluation is writing this directory right now") from None
    return f


def _write_run(out: Path, settings: Settings, on_disk: dict | None, command: list[str]) -> dict:
    now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    old = on_disk or {}
    algorithms = dict(old.get("algorithms", {}))
    policies = list(old.get("policies", []))
    for alg in settings.algorithms:
        algorithms[alg.name] = alg.to_dict()
        if alg.name not in policies:
            policies.append(alg.name)
    commands = list(old.get("commands", []))
    if command not in commands:
        commands.append(command)
    run = {
        **settings.extra,
        "evaluation": settings.kind,
        "command": command,
        "commands": commands,
        "policies": policies,
        "trials": settings.trials,
        "seed": settings.seed,
        "max_actions": settings.max_actions,
        "threshold": {**settings.rule.to_dict(), "label": settings.rule.label, "description": settings.rule.describe()},
        "overrides": settings.overrides,
        "ckpt": {**old.get("ckpt", {}), **settings.ckpts},
        **(
            {"reference": settings.reference or old.get("reference")}
            if settings.reference or old.get("reference")
            else {}
        ),
        "protocol": settings.protocol(),
        "algorithms": algorithms,
        "git_commit": git_commit(),
        "git_dirty": git_dirty(),
        "foldcell_version": __version__,
        "machine": machine(),
        "created": old.get("created", now),
        "updated": now,
    }
    write_atomic(out / RUN_FILE, json.dumps(run, indent=1, sort_keys=True))
    return run


def run_evaluation(
    settings: Settings,
    out: Path | None,
    workers: int | None,
    command: list[str],
    demo: Path | None = None,
    video: bool = False,
    shards: int | None = None,
    launcher: list[str] | tuple[str, ...] = (),
) -> dict:
    """Run (or resume) the evaluation into `out`; write its results (and with `video` each trial's
    MP4); returns figures. A folding evaluation first records (or takes from `demo`) its GOAL.
    `shards`: run the trials as that many Hydra launcher jobs (`launcher`: Hydra overrides such as
    hydra/launcher=submitit_slurm); `workers` is then each shard's (None: its machine's cores)."""
    if workers is not None and workers <= 0:
        raise UsageError(f"--workers={workers}: expected a positive number of processes")
    if shards is not None and shards <= 0:
        raise UsageError(f"--shards={shards}: expected a positive number of shard jobs")
    if launcher and shards is None:
        raise UsageError(f"{launcher[0]}: Hydra launcher settings go with --shards K (the trials as K launcher jobs)")
    if shards is not None:
        from evaluate.running.shard import check_launcher  # at call time: keeps hydra out of start-up

        check_launcher(list(launcher))
    out = Path(out) if out is not None else settings.default_out()
    on_disk = _check_existing(out, settings)
    if settings.reference is not None:
        known = list(dict.fromkeys([*(on_disk or {}).get("policies", []), *(a.name for a in settings.algorithms)]))
        if settings.reference not in known:
            raise UsageError(
                f"--reference={settings.reference}: not an algorithm of this evaluation ({', '.join(known)})"
            )
    jobs = [Job(a.name, settings.run_spec(a), out / LOGS_DIR / a.name, a.start) for a in settings.algorithms]
    _validate(settings, jobs)
    if demo is not None:  # a --demo that is no demonstration is refused before anything is written
        try:
            FoldDemonstration.load(demo)
        except FoldError as err:
            raise UsageError(str(err)) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(
            f"--out={out}: cannot create the directory ({err.strerror or err}); choose another --out"
        ) from None
    lock = _lock(out)
    try:
        _write_run(out, settings, on_disk, command)
        if settings.task == "fold":
            ensure_goal(out, settings.cell, settings.primitives, demo)
        if shards is None:
            figures = run_trials(jobs, settings.trials, settings.rule, workers or os.cpu_count() or 1)
        else:
            from evaluate.running.shard import launch  # at call time: keeps hydra out of start-up

            figures = launch(out, jobs, settings.trials, shards, workers, list(launcher))
        figures.update(write_outputs(out, video=video))
    finally:
        lock.close()
    figures["out"] = out
    return figures
