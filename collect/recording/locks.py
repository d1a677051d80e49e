"""Exclusive locks of a directory's writers (and shared locks of its readers), naming who holds them.

One writer at a time: `collect` (its run directory), `datasets build`, `label`, `dagger` and
`export` (their output dataset) each take an exclusive `flock` on a lock file before they write.
A second writer is refused at once with a message naming the holder: its pid, its command line
and when it started. The holder writes that into the lock file; where the file does not say (a
shared holder, or a file being rewritten), Linux's /proc/locks names the processes that hold it.

The kernel releases a `flock` when its process dies, however it dies (kill -9 included), so the
lock of a dead process is free: the next writer takes it over atomically and overwrites the dead
holder's details. The lock file itself is never deleted (deleting lock files races with the
processes that have them open).

A process may take the same lock again while it holds it (a DAgger round labels the version it
builds): the inner `acquire` returns a handle that releases nothing.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import time
from pathlib import Path


class LockError(RuntimeError):
    """The lock is held by another process, or its file cannot be created; the message says which."""


_held: dict[str, Lock] = {}  # lock path -> this process's handle


def command_line(pid: int | None = None) -> str:
    """A process's command line as it was started (this process's by default)."""
    try:
        raw = Path(f"/proc/{pid or os.getpid()}/cmdline").read_bytes()
        args = [a.decode(errors="replace") for a in raw.split(b"\0") if a]
    except OSError:
        args = [sys.executable, *sys.argv] if pid is None else []
    if args:
        args[0] = Path(args[0]).name
    return shlex.join(args) if args else "?"


def _boot_time() -> float | None:
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            if line.startswith("btime "):
                return float(line.split()[1])
    except OSError:
        pass
    return None


def process_start(pid: int) -> str | None:
    """When a (Linux) process started, as local time; None where /proc does not say."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])
        boot = _boot_time()
    except (OSError, ValueError, IndexError):
        return None
    if boot is None:
        return None
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(boot + ticks / os.sysconf("SC_CLK_TCK")))


def alive(pid: int) -> bool:
    """Whether a process with this id exists (and is not a zombie)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except (OSError, IndexError):
        return True


def _proc_lock_holders(fd: int) -> list[int]:
    """Pids holding a flock on the file open as `fd`, from /proc/locks (Linux); [] elsewhere."""
    st = os.fstat(fd)
    holders = []
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return []
    for line in lines:
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 fd:01:5678 0 EOF" (blocked waiters carry "->")
        if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
            continue
        try:
            pid, inode = int(parts[4]), int(parts[5].rsplit(":", 1)[1])
        except (ValueError, IndexError):
            continue
        if inode == st.st_ino and pid > 0 and pid != os.getpid():
            holders.append(pid)
    return sorted(set(holders))


def describe(holder: dict) -> str:
    text = f"pid {holder.get('pid')}"
    if holder.get("host") and holder["host"] != socket.gethostname():
        text += f" on {holder['host']}"
    if holder.get("command"):
        text += f" (`{holder['command']}`"
        text += f", started {holder['started']})" if holder.get("started") else ")"
    elif holder.get("started"):
        text += f" (started {holder['started']})"
    return text


def _holders(f, path: Path) -> str:
    """Who holds the lock on `path` (open as `f`), in words."""
    try:
        recorded = json.loads(path.read_text() or "null")
    except (OSError, ValueError):
        recorded = None
    pids = _proc_lock_holders(f.fileno())
    if isinstance(recorded, dict) and isinstance(recorded.get("pid"), int):
        if recorded["pid"] in pids or (not pids and alive(recorded["pid"])):
            return describe(recorded)
    if pids:
        return ", ".join(describe({"pid": p, "command": command_line(p), "started": process_start(p)}) for p in pids)
    return "another process"


class Lock:
    """A held lock; `release()` (or leaving its `with` block) gives it back."""

    def __init__(self, path: Path, file, shared: bool, previous: dict | None, owner: bool = True):
        self.path, self._file, self.shared, self.owner = path, file, shared, owner
        self.previous = previous  # the details a dead holder left in the file (a lock taken over), or None

    def release(self) -> None:
        if self.owner and self._file is not None:
            _held.pop(str(self.path), None)
            self._file.close()  # closing the descriptor releases the flock
        self._file = None

    close = release

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def acquire(path: Path, subject: str, *, shared: bool = False, error: type[Exception] = LockError) -> Lock:
    """Take the lock file `path` (created if missing) exclusively, or `shared` for readers.

    Refused at once (never waits) when another process holds it in a conflicting mode: raises
    `error` with "<subject> right now: <holder>". An exclusive holder records its pid, command
    line and start time in the file."""
    path = Path(path)
    held = _held.get(str(path))
    if held is not None:
        if not shared and held.shared:
            raise error(f"{subject}: this process holds {path} for reading and cannot also write it")
        return Lock(path, None, shared, None, owner=False)
    try:
        f = open(path, "a+")
    except OSError as err:
        if shared and err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            return Lock(
                path, None, shared, None, owner=False
            )  # a reader of a directory it cannot write: nothing to hold
        raise error(
            f"{path}: cannot create the lock file ({err.strerror or err}); check that {path.parent} is writable"
        ) from None
    try:
        fcntl.flock(f, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            f.close()
            raise error(f"{path}: cannot lock ({err.strerror or err})") from None
        who = _holders(f, path)
        f.close()
        raise error(f"{subject} right now: {who}; wait for it to finish, or stop that process") from None
    previous = None
    if not shared:
        try:
            f.seek(0)
            try:
                old = json.loads(f.read() or "null")
            except ValueError:
                old = None
            previous = old if isinstance(old, dict) else None
            f.truncate(0)  # the file is open for appending: the new details start at 0
            started = process_start(os.getpid()) or time.strftime("%Y-%m-%d %H:%M:%S")
            f.write(
                json.dumps(
                    {"pid": os.getpid(), "command": command_line(), "started": started, "host": socket.gethostname()}
                )
                + "\n"
            )
            f.flush()
        except (OSError, ValueError):
            pass  # the lock is held all the same; only the holder's description is missing
    lock = Lock(path, f, shared, previous)
    _held[str(path)] = lock
    return lock
