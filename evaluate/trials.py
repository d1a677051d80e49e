"""The trial scheduler: trials 0..T-1 of each algorithm as collection-stage episodes, in parallel.

Trial i of an algorithm is episode i of its collection run (`collect.collector.RunSpec`, run
directory `DIR/logs/<algorithm>/`), written by `collect.collector.collect_episode` (crash-safe
MCAP through `.part`), seeded from (seed, i) alone: so trial i of every algorithm starts from the
same crumple, and no result depends on the number of workers or the order trials finish in. The
collector counts transitions; an evaluation counts trials, hence this scheduler (the collector's
pool pattern: spawn processes, the main process's pid passed so an orphaned worker stops).

Resume: a trial whose complete `episode-<i>.mcap` exists is not run again; a leftover `.part` is
moved to `crashed/` (by `collect.collector.Run.prepare`, as the collector does) and its trial run
from scratch. Each finished trial's wall-clock time (not in the log itself) is appended to
`DIR/logs/<algorithm>/trials.jsonl`.
"""

from __future__ import annotations

import errno
import json
import multiprocessing as mp
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from collect.collector import EPISODES_DIR, CollectError, Run, RunSpec, build_cell_and_policy, collect_episode, episode_name
from evaluate.protocol import StopRule, TrialPolicy
from evaluate.settings import EvaluationError

TIMINGS_FILE = "trials.jsonl"


@dataclass
class Job:
    """One algorithm's trials."""

    name: str
    spec: RunSpec
    run_dir: Path
    start: str = "crumpled"  # the trials' start state

    def trial_path(self, i: int) -> Path:
        return self.run_dir / EPISODES_DIR / episode_name(i)

    def missing(self, trials: int) -> list[int]:
        """Trials without a complete log (a cheap look, before the directory is prepared)."""
        return [i for i in range(trials) if not self.trial_path(i).is_file()]


def record_timing(run_dir: Path, trial: int, result: dict) -> None:
    line = {"trial": trial, "wall_seconds": result["wall_seconds"], "log_seconds": result["log_seconds"], "transitions": result["transitions"]}
    with open(run_dir / TIMINGS_FILE, "a") as f:
        f.write(json.dumps(line, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_timings(run_dir: Path) -> dict[int, dict]:
    """trial -> its last timing record (a torn last line, from a kill mid-write, is ignored)."""
    out: dict[int, dict] = {}
    try:
        lines = (Path(run_dir) / TIMINGS_FILE).read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        try:
            rec = json.loads(line)
            out[int(rec["trial"])] = rec
        except (ValueError, KeyError, TypeError):
            continue
    return out


# ---- worker side ---------------------------------------------------------------------------

_worker: dict[str, Any] = {}


def _init_worker(parent_pid: int) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    _worker["parent"] = parent_pid


def _run_trial(spec_dict: dict, rule: dict, start: str, index: int, max_actions: int, path: str) -> dict:
    """Trial `index` in a worker; the worker keeps the last algorithm's cell and policy."""
    key = json.dumps([spec_dict, rule, start], sort_keys=True)
    if _worker.get("key") != key:
        old = _worker.pop("cell", None)
        _worker.pop("key", None)
        if old is not None:
            old.close()
        cell, policy = build_cell_and_policy(spec_dict)
        _worker.update(key=key, cell=cell, policy=TrialPolicy(policy, StopRule.from_dict(rule), start))
    return collect_episode(_worker["cell"], _worker["policy"], spec_dict, index, max_actions, Path(path), progress=None, parent_pid=_worker["parent"])


# ---- main side -----------------------------------------------------------------------------


def prepare(job: Job) -> set[int]:
    """Create or check the algorithm's run directory (crashed `.part` files go to crashed/);
    the trials already complete."""
    try:
        return set(Run(job.run_dir, job.spec).prepare())
    except CollectError as err:
        raise EvaluationError(str(err)) from err


def _root_cause(err: BaseException) -> str:
    while err.__cause__ is not None:
        err = err.__cause__
    return str(err) or type(err).__name__


def run_trials(jobs: list[Job], trials: int, rule: StopRule, workers: int) -> dict:
    """Run every missing trial of `jobs`; returns {"new": trials run now, "seconds": wall}."""
    done = {job.name: prepare(job) for job in jobs}
    pending = [(job, i) for job in jobs for i in range(trials) if i not in done[job.name]]
    bars = {
        job.name: tqdm(total=trials, initial=len([i for i in done[job.name] if i < trials]), desc=job.name, unit="trial", position=k, leave=True)
        for k, job in enumerate(jobs)
    }
    started = time.perf_counter()
    runs = {job.name: Run(job.run_dir, job.spec) for job in jobs}
    try:
        if pending:
            _schedule(pending, runs, bars, rule, max(1, min(workers, len(pending))))
    finally:
        for bar in bars.values():
            bar.close()
    return {"new": len(pending), "seconds": time.perf_counter() - started}


def _schedule(pending, runs, bars, rule: StopRule, workers: int) -> None:
    ctx = mp.get_context("spawn")  # no fork after MuJoCo/EGL have started
    queue = list(pending)
    running: dict[Any, tuple[Job, int]] = {}
    rule_dict = rule.to_dict()
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),))
    try:
        while queue or running:
            while queue and len(running) < workers:
                job, i = queue.pop(0)
                fut = pool.submit(_run_trial, job.spec.to_dict(), rule_dict, job.start, i, job.spec.episode_length, str(job.trial_path(i)))
                running[fut] = (job, i)
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in finished:
                job, i = running.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise
                except OSError as err:
                    what = "the disk is full" if err.errno == errno.ENOSPC else (err.strerror or str(err))
                    raise EvaluationError(
                        f"writing {getattr(err, 'filename', None) or job.run_dir}: {what}. Complete trials are untouched; "
                        "fix it and re-run the same command to resume."
                    ) from err
                except Exception as err:  # noqa: BLE001 - the trial's own error, named
                    raise EvaluationError(f"{job.name} trial {i}: {_root_cause(err)}") from err
                record_timing(job.run_dir, i, result)
                runs[job.name].log(f"trial {i}: {result['transitions']} actions, ended: {result['ended']}")
                bars[job.name].update(1)
    except BrokenProcessPool as err:
        raise EvaluationError(
            "an evaluation worker died (killed?). Complete trials are safe; re-run the same command to resume "
            "(a trial in progress is run again from its start)."
        ) from err
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
