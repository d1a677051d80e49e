"""Worker processes, the one way collection, evaluation and calibration run in parallel.

A pool's workers start by `spawn` (no fork after MuJoCo/EGL have started), render headless, die
with the main process however it ends (kill -9 included) and leave Ctrl-C to it. `run_tasks`
keeps every worker busy and hands each finished task back as it ends; `root_cause` turns a
worker's (or Hydra's) wrapped error into the line that names what is wrong.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

_parent: dict[str, int] = {}


def die_with_parent(parent_pid: int) -> None:
    """In a pool worker: die with the main process however it ends (kill -9 included) — the
    kernel's parent-death signal (Linux), then the parent check, for a parent that died before it
    was set — and leave Ctrl-C to the main process, which stops the run and its workers."""
    if mp.parent_process() is None or parent_pid == os.getpid():  # not a pool worker (a direct call)
        return
    if sys.platform.startswith("linux"):
        try:
            import ctypes  # only in workers, on Linux

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # prctl(PR_SET_PDEATHSIG, SIGKILL)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def parent_pid() -> int | None:
    """In a pool worker, the main process's pid (a worker checks it between actions); else None."""
    return _parent.get("pid")


def _start_worker(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    die_with_parent(parent)
    os.environ.setdefault("MUJOCO_GL", "egl")
    _parent["pid"] = parent
    if initializer is not None:
        initializer(*initargs)


def worker_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """`workers` spawned processes, each set up as above and then by `initializer(*initargs)`."""
    return ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), initializer, initargs),
    )


def run_tasks(
    pool: ProcessPoolExecutor,
    workers: int,
    next_task: Callable[[], tuple | None],
    finished: Callable[[Any, Future], None],
    poll: Callable[[], None] | None = None,
    poll_seconds: float = 0.2,
) -> None:
    """Keep `workers` tasks running until none is left: `next_task()` gives `(key, fn, *args)`, or
    None when no task can start now; each task's `finished(key, future)` is called as it ends (its
    error comes from `future.result()`). `poll()`, if given, runs every `poll_seconds` meanwhile."""
    running: dict[Future, Any] = {}
    while True:
        if poll is not None:
            poll()
        while len(running) < workers:
            task = next_task()
            if task is None:
                break
            key, fn, *args = task
            running[pool.submit(fn, *args)] = key
        if not running:
            return
        done, _ = wait(list(running), timeout=poll_seconds if poll is not None else None, return_when=FIRST_COMPLETED)
        for fut in done:
            finished(running.pop(fut), fut)


def terminate_workers(pool: ProcessPoolExecutor) -> None:
    """SIGTERM to each worker of the pool (SIGKILL after 10 s) and wait for them: the files they
    were writing stay `.part` files, which a re-run moves to crashed/ and writes again."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + 10
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(1)


def root_cause(err: BaseException) -> str:
    """The first line of the innermost error (Hydra wraps a target's own error, which names the
    field; a pool re-raises a worker's); a worker's traceback (`_RemoteTraceback`) is not a message."""
    while err.__cause__ is not None and type(err.__cause__).__name__ != "_RemoteTraceback":
        err = err.__cause__
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
