"""Clean stops and one-line refusals of a collection run (issue 11), through the real CLI and cell."""

import hashlib
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from side_by_side import side_by_side

ROOT = Path(__file__).resolve().parents[2]
BASE = ["rand", "--n", "7", "--reset-every", "3", "--seed", "5", "primitives.crumple_drops=2"]
ENV = {**os.environ, "TQDM_DISABLE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run(*args, out, check=True):
    r = subprocess.run(
        [sys.executable, "-m", "collect", *map(str, args), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=ENV,
    )
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


def start(*args, out):
    return subprocess.Popen(
        [sys.executable, "-m", "collect", *map(str, args), "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def one_line(stderr: str, *fragments: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def hashes(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((out / "episodes").glob("*.mcap"))}


def snapshot(root: Path) -> dict:
    def entry(p: Path):
        st = p.lstat()
        if stat.S_ISLNK(st.st_mode):
            return ("link", os.readlink(p))
        if stat.S_ISREG(st.st_mode):
            return ("file", st.st_mode, hashlib.sha256(p.read_bytes()).hexdigest())
        return ("other", st.st_mode)

    shot = {"siblings": sorted(p.name for p in root.parent.iterdir()), ".": entry(root)}
    if root.is_dir():
        shot.update({str(p.relative_to(root)): entry(p) for p in sorted(root.rglob("*"))})
    return shot


def alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


def children(pid: int) -> list[int]:
    return [int(c) for c in subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()]


def mid_run(out: Path, main) -> list[int]:
    """Wait until the run writes its second episode; the main process's children then (workers, resource tracker)."""
    part = out / "episodes" / "episode-000001.mcap.part"
    deadline = time.time() + 300
    while not (part.exists() and part.stat().st_size > 20_000) and time.time() < deadline and main.poll() is None:
        time.sleep(0.02)
    assert part.exists(), "the run never reached its second episode"
    kids = children(main.pid)
    assert len(kids) >= 2  # two workers (and multiprocessing's resource tracker)
    return kids


def none_survive(pids: list[int], seconds: float = 10) -> list[int]:
    deadline = time.time() + seconds
    while time.time() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    run(*BASE, "--workers", "1", out=out)
    return out


def test_kill_minus_nine_of_the_main_process_takes_its_workers_and_the_rerun_is_byte_identical(reference, tmp_path):
    out = tmp_path / "killed"
    main = start(*BASE, "--workers", "2", out=out)
    try:
        kids = mid_run(out, main)
        os.kill(main.pid, signal.SIGKILL)
        main.wait(timeout=60)
        assert none_survive(kids) == []  # no worker (nor the resource tracker) outlives it by 10 s
    finally:
        if main.poll() is None:
            main.kill()
    first = "episode-000000.mcap"
    assert hashes(out).get(first, hashes(reference)[first]) == hashes(reference)[first]  # a complete file is intact
    run(*BASE, "--workers", "2", out=out)  # its lock, of a dead process, is taken over
    assert hashes(out) == hashes(reference)
    assert json.loads((out / ".lock").read_text())["pid"] != main.pid


@pytest.mark.parametrize(
    "signum, code", [(signal.SIGTERM, 143), pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)]
)
def test_sigterm_and_sigint_stop_the_run_with_one_line_and_the_rerun_is_byte_identical(
    reference, tmp_path, signum, code
):
    out = tmp_path / "stopped"
    main = start(*BASE, "--workers", "2", out=out)
    try:
        kids = mid_run(out, main)
        complete_before = hashes(out)
        os.kill(main.pid, signum)
        _, err = main.communicate(timeout=120)
    finally:
        if main.poll() is None:
            main.kill()
    assert main.returncode == code
    line = one_line(err, "stopped: ", " of 7 transitions complete; re-run the same command to resume")
    assert line.startswith("stopped: ") and "KeyboardInterrupt" not in err
    assert none_survive(kids) == []
    log = (out / "collect.log").read_text()
    assert f"{signal.Signals(signum).name}: {line}" in log
    for name, digest in complete_before.items():  # nothing complete touched
        assert hashes(out)[name] == digest == hashes(reference)[name]
    if signum == signal.SIGTERM:
        run(*BASE, "--workers", "2", out=out)
        assert hashes(out) == hashes(reference)


def test_a_second_collection_into_a_run_directory_is_refused_naming_the_first(tmp_path):
    out = tmp_path / "run"
    first = start("rand", "--n", "2", "--reset-every", "2", "--workers", "1", "primitives.crumple_drops=1", out=out)
    try:
        lock = out / ".lock"
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if json.loads(lock.read_text())["pid"] == first.pid:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.005)
        os.kill(first.pid, signal.SIGSTOP)
        r = run(
            "rand",
            "--n",
            "2",
            "--reset-every",
            "2",
            "--workers",
            "1",
            "primitives.crumple_drops=1",
            out=out,
            check=False,
        )
        assert r.returncode == 1
        one_line(
            r.stderr,
            f"error: {out}: another collection is writing this run directory right now: pid {first.pid} (`",
            "-m collect rand",
            "started ",
        )
    finally:
        os.kill(first.pid, signal.SIGCONT)
        first.communicate(timeout=300)
    assert first.returncode == 0


def test_a_dead_holders_lock_is_taken_over(tmp_path):
    """A process that takes the lock and is killed -9: the next taker gets it, and learns whose it was."""
    from collect.recording.locks import acquire

    lock = tmp_path / ".lock"
    code = (
        f"from collect.recording.locks import acquire; import os; acquire({str(lock)!r}, 'x'); "
        "print(os.getpid(), flush=True); os.kill(os.getpid(), 9)"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    dead = int(r.stdout.split()[0])
    with acquire(lock, "x") as held:
        assert held.previous["pid"] == dead and json.loads(lock.read_text())["pid"] == os.getpid()


def test_workers_are_capped_at_the_episodes_with_a_warning_above_the_cores(tmp_path):
    r = run("rand", "--n", "1", "--workers", "999", "primitives.crumple_drops=1", out=tmp_path / "run")
    assert f"warning: --workers=999: more than the {os.cpu_count()} cores here" in r.stderr
    assert "note: --workers=999: capped at 1, the episodes that can run at once" in r.stderr
    assert "1 transitions in 1 episodes" in r.stdout and "with 1 worker(s)" in r.stdout


# ---- one-line refusals, before anything is written -------------------------------------------


def test_bad_values_and_overrides_are_one_line_before_the_run_directory_exists(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint\n")
    log = tmp_path / "episode.mcap"
    log.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    cases = [
        (("rand", "--n", "3", "--seed", "-1"), 1, "error: --seed=-1: expected a non-negative integer"),
        (
            ("rand", "--n", "3", "primitives.crumple_dropz=2"),
            2,
            "error: primitives.crumple_dropz: no such key in the config",
        ),
        (("rand", "--n", "3", "+foo=1"), 2, "error: +foo: unknown key(s) ['foo']"),
        (("rand", "--n", "3", "+primitives.foo=1"), 1, "error: primitives: unknown key(s) ['foo']; expected some of ["),
        (("rand", "--n", "3", "+cell.garment.foo=1"), 1, "garment: unknown key(s) ['foo']"),
        (("lp0ap1", "--n", "3", "--ckpt", text), 1, f"error: --ckpt {text}: a text file, not a PyTorch checkpoint"),
        (
            ("lp0ap1", "--n", "3", "--ckpt", log),
            1,
            f"error: --ckpt {log}: an MCAP episode log, not a PyTorch checkpoint",
        ),
    ]
    outs = [tmp_path / f"run-{i}" for i in range(len(cases))]
    results = side_by_side(lambda i: run(*cases[i][0], out=outs[i], check=False), range(len(cases)))
    for (args, code, message), out, r in zip(cases, outs, results):
        assert r.returncode == code, (args, r.stderr)
        one_line(r.stderr, message)
        assert not out.exists(), args


def test_an_out_of_another_kind_is_refused_and_left_byte_identical(reference, tmp_path):
    from datasets.build import build

    regular = tmp_path / "a-file"
    regular.write_text("mine")
    foreign = tmp_path / "photos"
    (foreign / "2024").mkdir(parents=True)
    (foreign / "cat.jpg").write_bytes(b"\xff\xd8")
    (foreign / "link").symlink_to(tmp_path, target_is_directory=True)
    os.mkfifo(foreign / "fifo")
    dataset = tmp_path / "ds"
    build([reference], dataset, ["test"])
    for out, message in (
        (
            regular,
            "exists and is not a directory; expected a new path, an empty directory or a run directory (with run.json)",
        ),
        (foreign, "holds files that are not a foldcell run (no run.json; e.g. 2024)"),
        (dataset, "is a dataset (manifest.json), not a run directory"),
    ):
        before = snapshot(out)
        r = run("rand", "--n", "1", "--workers", "1", out=out, check=False)
        assert r.returncode == 1
        one_line(r.stderr, f"error: --out {out}: {message}")
        assert snapshot(out) == before


def test_an_immutable_out_is_one_line(tmp_path):
    out = tmp_path / "frozen"
    out.mkdir()
    if subprocess.run(["chattr", "+i", str(out)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i (an immutable directory) is not available here")
    try:
        r = run("rand", "--n", "1", "--workers", "1", out=out, check=False)
        assert r.returncode == 1
        one_line(r.stderr, f"error: {out / '.lock'}: cannot create the lock file (Operation not permitted)")
        assert not any(out.iterdir())
    finally:
        subprocess.run(["chattr", "-i", str(out)])


def test_a_truncated_or_zeroed_complete_episode_is_named_set_aside_and_re_collected(reference, tmp_path):
    import shutil

    out = tmp_path / "damaged"
    shutil.copytree(reference, out)
    ep = out / "episodes"
    first, second = ep / "episode-000000.mcap", ep / "episode-000001.mcap"
    second.write_bytes(second.read_bytes()[: second.stat().st_size // 2])  # truncated
    first.write_bytes(b"\0" * first.stat().st_size)  # zeroed
    r = subprocess.run(
        [sys.executable, "-m", "collect", "inspect", str(out)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr
    assert "UNREADABLE episode-000000.mcap" in r.stdout and "UNREADABLE episode-000001.mcap" in r.stdout
    r = run(*BASE, "--workers", "1", out=out)
    assert "Traceback" not in r.stderr and "unreadable episode episode-000001.mcap" in r.stdout + r.stderr
    assert "unreadable episode episode-000000.mcap" in (out / "collect.log").read_text()
    assert hashes(out) == hashes(reference)  # re-collected byte-identically
    kept = sorted((out / "crashed").glob("*.mcap.bad"))
    assert len(kept) == 2  # never deleted
    assert (
        "set aside: crashed/episode-000000-unreadable-"
        in subprocess.run(
            [sys.executable, "-m", "collect", "inspect", str(out)], capture_output=True, text=True, timeout=120
        ).stdout
    )
