"""Collection runs: N transitions with a policy on the cell, as crash-safe episode logs, in parallel.

Episode i starts with a crumple (a folding policy's from the flat shirt) and is seeded from (split, seed, i) alone
(`collect.recording.splits`: collection runs draw from the `train` split unless told otherwise), so its bytes do not
depend on how many workers run or in which order. An episode holds at most `episode_length` transitions
and ends early when the policy's goal is reached (`stop_at_flat`) or the simulation was unstable.
The run ends with exactly N transitions in complete episodes: episode i may hold at most
min(episode_length, N - transitions of episodes 0..i-1), so near the end the scheduler waits for
earlier episodes before it starts the next one.

The run directory and resuming it: `collect.recording.run_dir`. The worker processes:
`collect.recording.workers`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from tqdm import tqdm

from collect import __version__
from collect.cell import CellFault
from collect.cell.config import PrimitiveConfig
from collect.compose import cell_max_workers
from collect.interfaces.live import publisher
from collect.recording import sharding
from collect.recording.files import write_atomic
from collect.recording.locks import acquire
from collect.recording.log import (
    EpisodeWriter,
    git_commit,
    git_dirty,
)
from collect.recording.rollout import rollout
from collect.recording.run_dir import (
    EPISODES_DIR,
    RUN_FILE,
    CollectError,
    Run,
    RunSpec,
    check_run_out,
    episode_name,
    with_checkpoint_hash,
    write_problem,
)
from collect.recording.splits import SplitError, check_split, start_rng
from collect.recording.workers import parent_pid, root_cause, run_tasks, terminate_workers, worker_pool

# The most transitions one run collects: far beyond any dataset of this cell (the paper's are thousands),
# so a larger --n is a typo that would otherwise collect for years.
MAX_TRANSITIONS = 10_000_000


class Stopped(CollectError):
    """A run stopped by SIGINT (exit 130) or SIGTERM (143): complete episodes kept, a re-run resumes."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


# ---- worker side ---------------------------------------------------------------------------

_worker: dict[str, Any] = {}


def build_cell_and_policy(spec_dict: dict):
    """The run's cell and policy from its config, as every worker builds them; a bad value fails
    with a CollectError that names it."""
    from hydra.utils import instantiate  # at call time: keeps hydra out of start-up

    try:
        PrimitiveConfig(**spec_dict["primitives"])
        cell = instantiate(spec_dict["cell"])
    except Exception as err:
        raise CollectError(f"the cell config: {root_cause(err)}") from err
    try:
        policy = instantiate(spec_dict["policy"], cell=cell, primitives=spec_dict["primitives"])
    except Exception as err:
        cell.close()
        raise CollectError(f"the policy config ({spec_dict['policy'].get('_target_')}): {root_cause(err)}") from err
    return cell, policy


def _init_worker(spec_dict: dict, progress) -> None:
    try:
        cell, policy = build_cell_and_policy(spec_dict)
    except Exception as err:  # reported by the worker's first episode: a failing initializer only breaks the pool
        _worker.update(init_error=f"a collection worker could not start: {root_cause(err)}")
        return
    _worker.update(cell=cell, policy=policy, progress=progress, spec=spec_dict)


def collect_episode(
    cell, policy, spec: dict, index: int, max_transitions: int, path: Path, progress=None, parent_pid=None
) -> dict:
    """Collect episode `index` into `path` (via `path.part`); returns its summary."""

    started = time.perf_counter()
    metadata = {
        "episode_index": str(index),
        "policy_name": policy.name,
        "seed": str(spec["seed"]),
        "split": spec["split"],
        "policy": spec["policy"],
        "policy_params": policy.config(),
        "cell": spec["cell"],
        "primitives": spec["primitives"],
        "max_transitions": str(max_transitions),
        "foldcell_version": __version__,
        "git_commit": git_commit(),
        "git_dirty": git_dirty(),
    }
    # Opened at o_0: the perception logged is the one of this episode's start (a randomised look is
    # drawn when the cell is reset).
    writer: EpisodeWriter | None = None

    live = publisher()  # None unless the run has --live (collect/interfaces/live.py)

    def log_start(obs, state) -> None:
        nonlocal writer
        keys = list(metadata)
        at = keys.index("cell") + 1  # where it always was: the same bytes as before looks existed
        ordered = {k: metadata[k] for k in keys[:at]} | {"perception": obs.perception.to_dict()}
        writer = EpisodeWriter(path, ordered | {k: metadata[k] for k in keys[at:]})
        writer.write_observation(0, obs, state)
        if live is not None:
            live.start(index, obs)

    def log_step(tr) -> None:
        writer.write_observation(tr.index + 1, tr.next_observation, tr.next_state)
        action = {
            **tr.result.to_dict(),
            "primitive": tr.result.primitive,
            "policy": policy.name,
            "policy_info": _jsonable(tr.action.info),
        }
        writer.write_step(tr.index, action, tr.record())
        if live is not None:
            live.step(index, tr, action)
        if progress is not None:
            progress.put(1)

    def parent_gone(t: int) -> str | None:
        if parent_pid is not None and os.getppid() != parent_pid:
            raise CollectError("the collection run's main process is gone; stopping this worker")
        return None

    try:
        result = rollout(
            cell,
            policy,
            start_rng(spec["split"], spec["seed"], index),
            max_actions=max_transitions,
            primitive_config=spec["primitives"],
            stop_at_goal=spec["stop_at_flat"],
            on_start=log_start,
            on_step=log_step,
            should_stop=parent_gone,
        )
        writer.close(ended=result.ended)
    except CellFault as err:
        # A real cell's fault: the arm is stopped; what was logged is kept, marked, and the run stops.
        if writer is None or writer.steps == 0:  # nothing to keep: the episode is redone when the run resumes
            if writer is not None:
                writer.abandon()
            kept = "No transition was logged"
        else:
            path = writer.close(ended=f"faulted: {err}")
            kept = f"Its {writer.steps} transitions are kept in {path} (ended: faulted)"
        raise CollectError(
            f"episode {index}: the cell faulted: {err}. {kept}; clear the fault at the cell and re-run the same "
            "command to resume"
        ) from err
    except BaseException:
        if writer is not None:
            writer.abandon()
        raise
    return {
        "index": index,
        "transitions": writer.steps,
        "ended": result.ended,
        "wall_seconds": time.perf_counter() - started,
        "log_seconds": writer.write_seconds,
        "policy_seconds": result.policy_seconds,
    }


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _run_in_worker(index: int, max_transitions: int, path: str) -> dict:
    w = _worker
    if "init_error" in w:
        raise CollectError(w["init_error"])
    return collect_episode(
        w["cell"], w["policy"], w["spec"], index, max_transitions, Path(path), w["progress"], parent_pid()
    )


# ---- main side -----------------------------------------------------------------------------


def collect(
    spec: RunSpec,
    out: Path,
    workers: int = 1,
    label: str = "collect",
    announce=None,
    shards: int | None = None,
    launcher: list[str] | tuple[str, ...] = (),
) -> dict:
    """Run (or resume) a collection into `out`; returns the run's figures. `announce(out)` is called
    once the spec, the cell and the policy have passed their checks, before anything is written.
    With `shards` K, the episodes run as K jobs of Hydra's launcher (`launcher`: its overrides),
    `workers` processes each; the episodes are those of a single-machine run, byte for byte."""
    if spec.n <= 0:
        raise CollectError(f"--n={spec.n}: expected a positive number of transitions")
    if spec.n > MAX_TRANSITIONS:
        raise CollectError(
            f"--n={spec.n}: expected at most {MAX_TRANSITIONS:,} transitions in one run; collect more in several runs"
        )
    if spec.episode_length <= 0:
        raise CollectError(f"episode length {spec.episode_length}: expected a positive number of actions")
    if workers <= 0:
        raise CollectError(f"--workers={workers}: expected a positive number of processes")
    if shards is not None and shards <= 0:
        raise CollectError(f"--shards={shards}: expected a positive number of launcher jobs")
    if launcher and shards is None:
        raise CollectError(f"{' '.join(launcher)}: launcher settings are for --shards K; add it, or drop them")
    if launcher:
        try:
            sharding.check_launcher(SHARD_CONFIG, list(launcher))
        except sharding.LauncherError as err:
            raise CollectError(str(err)) from None
    if isinstance(spec.seed, bool) or not isinstance(spec.seed, int) or spec.seed < 0:
        raise CollectError(
            f"--seed={spec.seed}: expected a non-negative integer (episode i is seeded from (split, seed, i))"
        )
    try:
        check_split(spec.split)
    except SplitError as err:
        raise CollectError(str(err)) from None
    _check_primitives(spec.primitives)
    _check_ckpt(spec.policy)
    spec = with_checkpoint_hash(spec)  # its identity: a retrained model at the same path is another run
    # SIGINT and SIGTERM from here on stop the run cleanly (at the scheduler's next look).
    with _StopSignals() as stop:
        # Build the cell and policy once here: a bad config value or checkpoint is refused with its own
        # message before the run directory is touched.
        cell, _ = build_cell_and_policy(spec.to_dict())
        cell.close()
        cell_workers, cell_kind = cell_max_workers(spec.cell)
        if stop.signum:
            raise stop.stopped(0, spec.n, None)
        run = Run(out, spec)
        check_run_out(run.out)  # before anything is written
        if announce is not None:
            announce(run.out)
        try:
            run.out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise CollectError(
                f"{run.out}: cannot create the run directory ({err.strerror or err}); choose another --out"
            ) from err
        lock = _lock(run.out)
        try:
            done = run.prepare()
            if cell_workers is not None and shards is not None and shards > 1:
                raise CollectError(f"--shards={shards}: a {cell_kind} is driven by one process; collect it unsharded")
            if cell_workers is not None and workers > cell_workers:
                note = f"--workers={workers}: capped at {cell_workers}: a {cell_kind} is driven by one process"
                print(f"note: {note}", file=sys.stderr)
                run.log(note)
                workers = cell_workers
            if shards is not None:
                return _schedule_sharded(run, spec, done, shards, workers, list(launcher), label, stop)
            workers = _worker_count(run, spec, done, workers)
            return _schedule(run, spec, done, workers, label, stop)
        finally:
            lock.close()


def _lock(out: Path):
    """The run directory's lock (`.lock`, holding the holder's pid, command and start time)."""

    return acquire(out / ".lock", f"{out}: another collection is writing this run directory", error=CollectError)


class _StopSignals:
    """While active (main thread only), SIGINT and SIGTERM only note the request; the scheduler
    then stops the workers and the run, with one line."""

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._previous[s] = signal.signal(s, self._note)
        return self

    def _note(self, signum, frame) -> None:
        self.signum = self.signum or signum

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def stopped(self, complete: int, n: int, run: Run | None) -> Stopped:
        message = f"stopped: {complete} of {n} transitions complete; re-run the same command to resume"
        if run is not None:
            run.log(f"{signal.Signals(self.signum).name}: {message}")
        return Stopped(message, 128 + int(self.signum))


def _check_primitives(primitives: dict) -> None:
    known = sorted(f.name for f in dataclasses.fields(PrimitiveConfig))
    unknown = sorted(set(primitives) - set(known))
    if unknown:
        raise CollectError(f"primitives: unknown key(s) {unknown}; expected some of {known}")


def _check_ckpt(policy: dict) -> None:
    """A checkpoint that is plainly not one (a text file, an episode log) is refused by name."""
    ckpt = policy.get("ckpt")
    if not isinstance(ckpt, str) or ckpt in ("", "???"):
        return
    path = Path(ckpt)
    expected = "expected a training run's checkpoints/best.ckpt (python -m train)"
    if path.is_dir():
        raise CollectError(f"--ckpt {path}: a directory, not a PyTorch checkpoint; {expected}")
    if not path.is_file():
        return  # the policy says that it is missing
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError as err:
        raise CollectError(f"--ckpt {path}: unreadable ({err.strerror or err})") from None
    if head.startswith(b"PK\x03\x04") or head.startswith(b"\x80"):
        return  # torch.save's zip archive, or an older pickle
    if head.startswith(b"\x89MCAP"):
        what = "an MCAP episode log"
    elif not head:
        what = "an empty file"
    else:
        try:
            head.decode("utf-8")
            what = "a text file"
        except UnicodeDecodeError:
            what = "binary data of another format"
    raise CollectError(f"--ckpt {path}: {what}, not a PyTorch checkpoint; {expected}")


def _worker_count(run: Run, spec: RunSpec, done: dict[int, int], workers: int) -> int:
    """At most one worker per episode that can run at once; a warning above the core count."""
    cores = os.cpu_count() or 1
    if workers > cores:
        note = f"--workers={workers}: more than the {cores} cores here; the workers share them (no faster)"
        print(f"warning: {note}", file=sys.stderr)
        run.log(f"warning: {note}")
    episodes = max(1, math.ceil((spec.n - sum(done.values())) / spec.episode_length))
    if workers > episodes:
        note = f"--workers={workers}: capped at {episodes}, the episodes that can run at once"
        print(f"note: {note}", file=sys.stderr)
        run.log(note)
        workers = episodes
    return workers


def _schedule(
    run: Run, spec: RunSpec, done: dict[int, int], workers: int, label: str, stop: _StopSignals | None = None
) -> dict:
    n, length = spec.n, spec.episode_length
    have = sum(done.values())
    if have > n:
        raise CollectError(f"{run.out}: holds {have} transitions, more than --n={n}; not a prefix of this run")
    spec_dict = spec.to_dict()
    progress = mp.get_context("spawn").Queue()  # the workers' transitions, for the progress bar
    bar = tqdm(total=n, initial=have, unit="transition", desc=label, smoothing=0.05)
    known = dict(done)  # episode index -> transitions, of finished episodes
    assigned: dict[int, int] = {}  # running episode index -> its transition budget
    next_index = 0
    empty_in_a_row = 0
    started = time.perf_counter()
    figures = {"wall": 0.0, "log": 0.0, "new": 0}

    def budget(i: int) -> int | None:
        """Episode i's budget min(length, n - transitions before it), or None until it is certain.

        Every episode before i is finished or running (dispatch is in index order); a running one
        ends with at most its budget, so the true remainder is at least `floor`."""
        floor = n - sum(known.get(j, 0) for j in range(i)) - sum(b for j, b in assigned.items() if j < i)
        if floor >= length:
            return length
        if any(j < i for j in assigned):
            return None
        return max(0, floor)

    def next_task():
        nonlocal next_index
        while next_index in known:
            next_index += 1
        b = budget(next_index)
        if not b:
            return None  # nothing can start until an earlier episode ends (or nothing is left)
        i, next_index = next_index, next_index + 1
        assigned[i] = b
        return i, _run_in_worker, i, b, str(run.episodes_dir / episode_name(i))

    def finished(i: int, fut) -> None:
        nonlocal empty_in_a_row
        del assigned[i]
        result = fut.result()
        known[i] = result["transitions"]
        figures["wall"] += result["wall_seconds"]
        figures["log"] += result["log_seconds"]
        figures["new"] += result["transitions"]
        run.log(f"episode {i}: {result['transitions']} transitions, ended: {result['ended']}")
        empty_in_a_row = empty_in_a_row + 1 if result["transitions"] == 0 else 0
        if empty_in_a_row >= 20:
            raise CollectError(
                f"20 episodes in a row ended with no transition (last: {result['ended']}); check the policy and cell"
            )
        bar.n = sum(known.values())
        bar.refresh()

    def poll() -> None:
        if stop is not None and stop.signum:
            terminate_workers(pool)
            raise stop.stopped(sum(known.values()), n, run)
        _drain(progress, bar)

    try:
        with worker_pool(workers, _init_worker, (spec_dict, progress)) as pool:
            run_tasks(pool, workers, next_task, finished, poll)
    except BrokenProcessPool as err:
        run.log(f"a worker died: {err}")
        raise CollectError(
            f"a collection worker died (killed?). Complete episodes in {run.episodes_dir} are safe; "
            "re-run the same command to resume (its partial episode is re-collected)."
        ) from err
    except OSError as err:
        run.log(f"write error: {err}")
        raise CollectError(
            f"writing {getattr(err, 'filename', None) or run.episodes_dir}: "
            f"{write_problem(err)}. Complete episodes are untouched; "
            "free space (or fix permissions) and re-run the same command to resume."
        ) from err
    finally:
        _drain(progress, bar)
        bar.close()
    elapsed = time.perf_counter() - started
    if sum(known.values()) != n:
        raise CollectError(f"{run.out}: ended with {sum(known.values())} transitions instead of {n}")
    out = {
        "transitions": n,
        "new_transitions": figures["new"],
        "episodes": len(known),
        "seconds": elapsed,
        "transitions_per_second": figures["new"] / elapsed if elapsed > 0 else 0.0,
        "log_fraction": figures["log"] / figures["wall"] if figures["wall"] > 0 else 0.0,
        "workers": workers,
    }
    run.log(f"complete: {json.dumps(out)}")
    return out


def _drain(progress, bar) -> None:
    n = 0
    while True:
        try:
            n += progress.get_nowait()
        except queue_mod.Empty:
            break
        except (OSError, ValueError, EOFError):
            break
    if n:
        bar.update(n)


# ---- sharded: the episodes as K jobs of Hydra's launcher ----------------------------------

SHARD_CONFIG = "collect_shard"  # conf/collect_shard.yaml, the shard jobs' config
TASKS_FILE = "tasks-{round}.json"


def plan_round(done: dict[int, int], n: int, length: int) -> list[tuple[int, int]]:
    """The episodes (index, transition budget) that can run now, with the budgets the single-machine
    scheduler gives them: in index order, each of full `length` while the transitions still wanted
    cover it with every earlier one at its full budget; a short last episode only once all before it
    are done (its budget is then certain). Empty when nothing is left to run."""
    tasks: list[tuple[int, int]] = []
    have, i = 0, 0
    while True:
        if i in done:
            have += done[i]
            i += 1
            continue
        left = n - have - sum(b for _, b in tasks)
        if left >= length:
            tasks.append((i, length))
            i += 1
            continue
        if not tasks and left > 0:
            tasks.append((i, left))
        return tasks


def _schedule_sharded(
    run: Run, spec: RunSpec, done: dict[int, int], shards: int, workers: int, launcher: list[str], label: str, stop
) -> dict:
    """Rounds of K launcher jobs until the run holds its n transitions: each round runs the episodes
    whose budgets are certain (`plan_round`), shard k those of index i % K == k."""
    n = spec.n
    if sum(done.values()) > n:
        raise CollectError(
            f"{run.out}: holds {sum(done.values())} transitions, more than --n={n}; not a prefix of this run"
        )
    started, new, rounds = time.perf_counter(), 0, 0
    known = dict(done)
    while tasks := plan_round(known, n, spec.episode_length):
        rounds += 1
        stamp = time.strftime("%Y%m%d-%H%M%S")
        tasks_file = run.out / sharding.SHARDS_DIR / TASKS_FILE.format(round=f"{stamp}-{rounds}")
        tasks_file.parent.mkdir(exist_ok=True)
        write_atomic(tasks_file, json.dumps(tasks))
        run.log(f"round {rounds}: {len(tasks)} episodes in {shards} shards ({tasks_file.name})")
        paths = [run.episodes_dir / episode_name(i) for i, _ in tasks]
        code, log = sharding.run_launcher(
            "collect.recording.shard",
            run.out,
            shards,
            [f"tasks={sharding.quote(tasks_file)}", f"workers={workers}"],
            launcher,
            total=len(tasks),
            done=lambda paths=paths: sum(p.is_file() for p in paths),
            desc=f"{label}: {len(tasks)} episodes in {shards} shards",
            unit="episode",
            stop_requested=lambda: bool(stop is not None and stop.signum),
        )
        if code is None:
            raise stop.stopped(sum(known.values()), n, run)
        missing = [i for (i, _), p in zip(tasks, paths) if not p.is_file()]
        if code != 0 or missing:
            failed = sorted({i % shards for i in missing})
            where = ", ".join(f"shard {k} ({log.parent / stamp_dir(log)}/shard-{k})" for k in failed) or "a shard"
            first = f", e.g. episode {missing[0]}" if missing else ""
            run.log(f"round {rounds}: the launcher exited {code}; {len(missing)} episodes missing")
            raise CollectError(
                f"{where} of {shards} did not finish {len(missing)} episode(s){first} (the launcher exited {code}: "
                f"{sharding.failure_reason(log)}; all output: {log}). Complete episodes are kept; re-run the same "
                "command to resume."
            )
        before = sum(known.values())
        known = run.prepare()
        new += sum(known.values()) - before
    if sum(known.values()) != n:
        raise CollectError(f"{run.out}: ended with {sum(known.values())} transitions instead of {n}")
    elapsed = time.perf_counter() - started
    out = {
        "transitions": n,
        "new_transitions": new,
        "episodes": len(known),
        "seconds": elapsed,
        "transitions_per_second": new / elapsed if elapsed > 0 else 0.0,
        "log_fraction": None,  # measured inside the shard jobs, not here
        "workers": workers,
        "shards": shards,
        "rounds": rounds,
    }
    run.log(f"complete: {json.dumps(out)}")
    return out


def stamp_dir(log: Path) -> str:
    """The launcher's job folder of a launch log `launch-<stamp>.log`: `<stamp>`."""
    return log.stem.removeprefix("launch-")


def run_shard(out: Path, shard: int, shards: int, tasks_file: Path, workers: int | None = None) -> int:
    """Shard `shard` of `shards`: the episodes of `tasks_file` with index i % shards == shard not yet
    complete, into `out`'s episodes folder with `workers` processes; returns how many it ran."""
    if not 0 <= shard < shards:
        raise CollectError(f"shard={shard}: expected 0 <= shard < shards={shards}")
    out = Path(out)
    try:
        spec_dict = json.loads((out / RUN_FILE).read_text())
        tasks = [(int(i), int(b)) for i, b in json.loads(Path(tasks_file).read_text())]
    except (OSError, ValueError, TypeError) as err:
        raise CollectError(f"{out}: the coordinator's {RUN_FILE} or {tasks_file} is unreadable ({err})") from err
    episodes = out / EPISODES_DIR
    mine = [(i, b) for i, b in tasks if i % shards == shard and not (episodes / episode_name(i)).is_file()]
    if not mine:
        return 0
    workers = max(1, min(workers or os.cpu_count() or 1, len(mine)))
    queue = list(mine)

    def next_task():
        if not queue:
            return None
        i, b = queue.pop(0)
        return i, _run_in_worker, i, b, str(episodes / episode_name(i))

    def finished(i: int, fut) -> None:
        fut.result()

    with worker_pool(workers, _init_worker, (spec_dict, None)) as pool:
        run_tasks(pool, workers, next_task, finished)
    return len(mine)
