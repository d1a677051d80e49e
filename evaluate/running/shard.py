"""Scale-out: an evaluation's trials as K jobs of Hydra's launcher, into one evaluation directory.

`python -m evaluate flatten|fold|ablations|sweep ... --shards K [hydra/launcher=submitit_slurm
hydra.launcher.partition=...]` is the coordinator (`launch`): it checks the settings, writes
DIR/run.json and prepares every log directory once (crashed `.part` files to crashed/), then runs

    python -m evaluate.running.shard --multirun dir=DIR shards=K shard=0,1,...,K-1 [hydra overrides]

(this module's `hydra.main`, config conf/evaluate_shard.yaml) and waits for it, showing the trials
as they complete. Shard k runs the trials i with i % K == k of every algorithm of the command with
`workers` processes, straight into `DIR/logs/<algorithm>/episodes/` (each trial is its own
crash-safe log file, written through `.part` and renamed), its timings into its own
`trials.shard-<k>-of-<K>.jsonl`. No shard writes run.json or touches another shard's trials. The
coordinator then writes the results from the logs, as `report` does: a sharded run's results and
logs are those of a single-machine run (trial i is seeded from (seed, i) alone). The launcher's
own files (submitit's logs, Hydra's job configs) go to `DIR/shards/<time>/`, and its output to
`DIR/shards/launch-<time>.log`.

Killed, the command resumes as any evaluation: complete trials are kept, the rest run again.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import hydra
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig
from tqdm import tqdm

from collect.paths import conf_dir
from evaluate.reporting.results import load_run
from evaluate.running.settings import LOGS_DIR, EvaluationError, Settings, UsageError, _hydra_message
from evaluate.running.trials import Job, prepare, run_trials

SHARDS_DIR = "shards"


def _quote(value: str) -> str:
    """A Hydra override value quoted (a path may hold `,` `=` or spaces)."""
    return "'" + str(value).replace("\\", "\\\\").replace("'", "\\'") + "'"


def launcher_overrides(extra: list[str]) -> tuple[list[str], list[str]]:
    """Split the command line's overrides into Hydra's own (hydra/launcher=..., hydra.launcher.*,
    for the shard jobs) and the evaluation's."""
    hydra_own = [o for o in extra if o.lstrip("+~").startswith(("hydra/", "hydra."))]
    return hydra_own, [o for o in extra if o not in hydra_own]


def check_launcher(overrides: list[str]) -> None:
    """Compose the shard config with the Hydra overrides (a launcher and its settings) as shard 0
    would: an unknown launcher or setting is refused by name before anything is written."""

    if not overrides:
        return
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            compose("evaluate_shard", overrides=["dir=.", "shards=1", "shard=0", *overrides], return_hydra_config=True)
    except Exception as err:  # noqa: BLE001 - Hydra's own message names the override
        raise UsageError(
            f"{' '.join(overrides)}: {_hydra_message(err).rstrip('.')} (the shard jobs' Hydra launcher settings)"
        ) from None
    finally:
        GlobalHydra.instance().clear()


def _reason(log: Path) -> str:
    """Why the launcher failed, from its output: the last `...Error: message` line, else the first line."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines()[1:] if line.strip()]
    except OSError:
        return "no output"
    lines = [line for line in lines if "HYDRA_FULL_ERROR" not in line and not line.startswith("[")]
    errors = [line for line in lines if re.match(r"^[\w.]*(Error|Exception)\b.*: ", line)]
    return (errors[-1] if errors else lines[0] if lines else "no output")[:500]


def launch(out: Path, jobs: list[Job], trials: int, shards: int, workers: int | None, overrides: list[str]) -> dict:
    """Run the missing trials of `jobs` as `shards` launcher jobs; returns {"new", "seconds"}."""
    out = Path(out).resolve()
    done = {job.name: prepare(job) for job in jobs}
    pending = [(job, i) for job in jobs for i in range(trials) if i not in done[job.name]]
    started = time.perf_counter()
    if not pending:
        return {"new": 0, "seconds": 0.0}
    stamp = time.strftime("%Y%m%d-%H%M%S")
    (out / SHARDS_DIR).mkdir(exist_ok=True)
    log = out / SHARDS_DIR / f"launch-{stamp}.log"
    names = ",".join(_quote(job.name) for job in jobs)
    cmd = [
        sys.executable,
        "-m",
        "evaluate.running.shard",
        "--multirun",
        f"dir={_quote(out)}",
        f"shards={shards}",
        "shard=" + ",".join(str(k) for k in range(shards)),
        f"names=[{names}]",
        f"workers={workers if workers is not None else 'null'}",
        f"hydra.sweep.dir={_quote(out / SHARDS_DIR / stamp)}",
        *overrides,
    ]

    bar = tqdm(total=len(pending), unit="trial", desc=f"{len(pending)} trials in {shards} shards")
    with open(log, "w") as f:
        f.write(" ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "HYDRA_FULL_ERROR": "0"})
        try:
            while proc.poll() is None:
                time.sleep(1.0)
                bar.update(sum(job.trial_path(i).is_file() for job, i in pending) - bar.n)
        except BaseException:
            proc.terminate()
            proc.wait(30)
            raise
        finally:
            bar.update(sum(job.trial_path(i).is_file() for job, i in pending) - bar.n)
            bar.close()
    if proc.returncode != 0:
        raise EvaluationError(
            f"the shard jobs failed (exit {proc.returncode}): {_reason(log)} (all output: {log}). "
            "Complete trials are kept; re-run the same command to resume."
        )
    missing = [f"{job.name} trial {i}" for job, i in pending if not job.trial_path(i).is_file()]
    if missing:
        raise EvaluationError(
            f"the shard jobs ended but {len(missing)} trials have no log "
            f"(e.g. {missing[0]}; output: {log}); re-run to resume"
        )
    return {"new": len(pending), "seconds": time.perf_counter() - started}


def run_shard(out: Path, shard: int, shards: int, names: list[str] | None = None, workers: int | None = None) -> dict:
    """Shard `shard` of `shards`: trials i % shards == shard of the named algorithms of DIR's run.json."""

    if not 0 <= shard < shards:
        raise UsageError(f"shard={shard}: expected 0 <= shard < shards={shards}")
    out = Path(out)
    settings = Settings.from_run(load_run(out))
    known = [a.name for a in settings.algorithms]
    unknown = [n for n in names or [] if n not in known]
    if unknown:
        raise UsageError(f"names: {unknown[0]!r} is not an algorithm of {out}/run.json ({', '.join(known)})")
    algs = [a for a in settings.algorithms if not names or a.name in names]
    jobs = [Job(a.name, settings.run_spec(a), out / LOGS_DIR / a.name, a.start) for a in algs]
    return run_trials(jobs, settings.trials, settings.rule, workers or os.cpu_count() or 1, shard=(shard, shards))


@hydra.main(config_path=str(conf_dir()), config_name="evaluate_shard", version_base="1.3")
def main(cfg: DictConfig) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    names = list(cfg.names) if cfg.names is not None else None
    figures = run_shard(
        Path(str(cfg.dir)), int(cfg.shard), int(cfg.shards), names, None if cfg.workers is None else int(cfg.workers)
    )
    print(f"shard {cfg.shard} of {cfg.shards}: {figures['new']} trials in {figures['seconds']:.1f} s")
    return int(figures["new"])


if __name__ == "__main__":
    main()
