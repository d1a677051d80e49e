"""Never lose or misreport data (issue 11), on real logs and datasets from the sim: one writer of a
dataset at a time, content hashes and value ranges, safe output paths, stale staging, one-line errors."""

import hashlib
import json
import os
import random
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datasets import schema as S
from datasets.__main__ import main as datasets_main
from datasets.build import build, write_manifest
from datasets.labels import label_with_oracle
from datasets.validate import check, validate

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "TQDM_DISABLE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def cli(*args, cwd=ROOT, **kw):
    env = {**ENV, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "datasets", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        **kw,
    )


def start(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "datasets", *map(str, args)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def one_line(stderr: str, *fragments: str) -> str:
    """The one line an error is: no traceback, every fragment in it."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def wait_for_lock(lock: Path, pid: int, timeout=120) -> None:
    """Until process `pid` holds the lock (it records itself in the lock file)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            if json.loads(lock.read_text() or "null")["pid"] == pid:
                return
        except (OSError, ValueError, TypeError, KeyError):
            pass
        time.sleep(0.002)
    raise AssertionError(f"process {pid} never took {lock}")


def paused_holder(proc, lock: Path):
    """Stop `proc` (SIGSTOP) the moment it holds `lock`: a writer caught mid-write, deterministically."""
    wait_for_lock(lock, proc.pid)
    os.kill(proc.pid, signal.SIGSTOP)


def resume(proc):
    os.kill(proc.pid, signal.SIGCONT)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    return out


def snapshot(root: Path) -> dict:
    """Everything at and under `root`, and its siblings' names: type, mode, bytes, link targets."""

    def entry(p: Path):
        st = p.lstat()
        if stat.S_ISLNK(st.st_mode):
            return ("link", os.readlink(p))
        if stat.S_ISREG(st.st_mode):
            return ("file", st.st_mode, hashlib.sha256(p.read_bytes()).hexdigest())
        return ("other", st.st_mode, st.st_ino)

    shot = {"siblings": sorted(p.name for p in root.parent.iterdir()), str(root): entry(root)}
    if root.is_dir() and not root.is_symlink():
        for p in sorted(root.rglob("*")):
            shot[str(p)] = entry(p)
    return shot


def files(d: Path) -> dict[str, str]:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()
    }


def episode_ids(ds: Path) -> set[str]:
    return {e["episode_id"] for e in pq.read_table(ds / S.EPISODES_FILE).to_pylist()}


@pytest.fixture(scope="module")
def two_runs(run_dir, tmp_path_factory):
    """Two run directories of real logs: episodes 0 and 1, and episode 2."""
    base = tmp_path_factory.mktemp("two-runs")
    logs = sorted((run_dir / "episodes").glob("*.mcap"))
    a, b = base / "a" / "episodes", base / "b" / "episodes"
    a.mkdir(parents=True)
    b.mkdir(parents=True)
    for f in logs[:2]:
        shutil.copy(f, a)
    shutil.copy(logs[2], b)
    ids = lambda d: {hashlib.sha256(f.read_bytes()).hexdigest()[:16] for f in d.glob("*.mcap")}  # noqa: E731
    return a.parent, b.parent, ids(a), ids(b)


@pytest.fixture(scope="module")
def labelled(run_dir, tmp_path_factory):
    ds = tmp_path_factory.mktemp("labelled") / "ds"
    build([run_dir], ds, ["test"])
    label_with_oracle(ds)
    return ds


# ---- one writer at a time --------------------------------------------------------------------


def test_two_concurrent_builds_into_one_dataset_one_is_refused_naming_the_other_and_no_episode_is_lost(
    two_runs, tmp_path
):
    a, b, ids_a, ids_b = two_runs
    ds = tmp_path / "ds"
    first = start("build", a, "--out", ds)
    paused_holder(first, tmp_path / ".ds.lock")
    second = cli("build", b, "--out", ds)
    assert second.returncode == 1
    one_line(
        second.stderr,
        f"{ds}: another process is writing or reading this dataset right now: pid {first.pid} (`",
        "-m datasets build",
        "started ",
        "wait for it to finish",
    )
    resume(first)
    assert episode_ids(ds) == ids_a
    assert cli("build", b, "--out", ds).returncode == 0
    assert episode_ids(ds) == ids_a | ids_b and validate(ds) == []

    # Unpaused, racing: whatever the order, every build that says it added its episodes did.
    race = tmp_path / "race"
    procs = [start("build", src, "--out", race) for src in (a, b)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    succeeded = [ids for (rc, _), ids in zip(results, (ids_a, ids_b)) if rc == 0]
    assert succeeded and episode_ids(race) == set().union(*succeeded)
    for rc, err in results:
        if rc:
            one_line(err, "another process is writing or reading this dataset right now: pid ")


def test_a_second_labeller_is_refused_while_the_first_labels_and_no_label_is_lost(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    first = start("label", ds, "--labeler", "oracle")
    paused_holder(first, tmp_path / ".ds.lock")
    second = cli("label", ds, "--labeler", "oracle")
    assert second.returncode == 1
    one_line(second.stderr, f"right now: pid {first.pid} (`", "-m datasets label")
    labelled = resume(first)
    n = int(labelled.split(": ", 1)[1].split(" labels on 10 observations")[0])
    assert n > 10 and json.loads((ds / S.MANIFEST_FILE).read_text())["counts"]["labels"] == n
    assert "0 labels on 0 observations" in cli("label", ds, "--labeler", "oracle").stdout  # all labelled, once
    assert validate(ds) == []


def test_a_dagger_round_holds_its_version_and_its_parent(labelled, tmp_path):
    parent = tmp_path / "parent"
    shutil.copytree(labelled, parent)
    before = files(parent)
    out = tmp_path / "v1"
    args = [
        "dagger",
        "--parent",
        parent,
        "--out",
        out,
        "--round",
        "1",
        "--policy",
        "aep",
        "--n",
        "3",
        "--runs",
        tmp_path / "runs",
        "primitives.crumple_drops=2",
    ]
    first = start(*args)
    wait_for_lock(tmp_path / ".v1.lock", first.pid)
    # The parent's read lock is taken just after out's: stop the round once it is collecting.
    deadline = time.time() + 120
    while not (tmp_path / "runs" / "v1-round1").exists() and time.time() < deadline:
        time.sleep(0.002)
    os.kill(first.pid, signal.SIGSTOP)
    second = cli(*args)
    assert second.returncode == 1
    one_line(
        second.stderr,
        f"{out}: another process is writing or reading this dataset right now: pid {first.pid} (`",
        "-m datasets dagger",
    )
    # The parent is held for reading: a writer of it waits its turn (is refused) too.
    writer = cli("label", parent, "--labeler", "oracle")
    assert writer.returncode == 1
    one_line(writer.stderr, f"{parent}: another process is writing or reading this dataset right now: pid {first.pid}")
    assert "round 1" in resume(first)
    m = json.loads((out / S.MANIFEST_FILE).read_text())
    assert m["counts"]["transitions"] == 10 and episode_ids(out) >= episode_ids(parent)
    assert files(parent) == before and validate(out) == []  # the parent untouched


def test_two_concurrent_exports_into_one_directory_one_is_refused(labelled, tmp_path):
    out = tmp_path / "lr"
    first = start("export", labelled, "--format", "lerobot", "--out", out)
    paused_holder(first, tmp_path / ".lr.lock")
    second = cli("export", labelled, "--format", "lerobot", "--out", out)
    assert second.returncode == 1
    one_line(
        second.stderr,
        f"{out}: another process is writing or reading this dataset right now: pid {first.pid} (`",
        "-m datasets export",
    )
    assert "3 episodes, 7 frames" in resume(first)
    again = cli("export", labelled, "--format", "lerobot", "--out", out)  # an export never writes over another
    assert again.returncode == 1
    one_line(again.stderr, "already exists and is not empty; refusing to overwrite it")


# ---- content integrity -------------------------------------------------------------------------


def test_every_single_byte_flip_is_reported_by_file(labelled, tmp_path, capsys):
    files = sorted(p for p in labelled.rglob("*") if p.is_file())
    assert {p.parent.name for p in files} >= {S.TRANSITIONS_DIR, S.LABELS_DIR} and (labelled / S.MANIFEST_FILE) in files
    rng = random.Random(11)
    copy = tmp_path / "ds"
    for trial in range(20):
        # Every file gets flips (a dataset is mostly transitions bytes; the manifest matters as much).
        f = files[trial % len(files)] if trial < len(files) else rng.choice(files)
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(labelled, copy)
        target = copy / f.relative_to(labelled)
        data = bytearray(target.read_bytes())
        at = rng.randrange(len(data))
        data[at] ^= rng.randrange(1, 256)
        target.write_bytes(bytes(data))
        capsys.readouterr()
        rc = datasets_main(["validate", str(copy)])
        err = capsys.readouterr().err
        assert rc == 1 and str(target) in err, (trial, str(target), at, err)


def test_values_out_of_range_are_reported_even_with_matching_hashes(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    f = max((ds / S.TRANSITIONS_DIR).glob("*.parquet"), key=lambda p: pq.ParquetFile(p).metadata.num_rows)
    rows = pq.read_table(f).to_pylist()
    rows[1]["coverage_after"] = 2.6e182  # the flip of issue 11: still a valid float
    rows[0]["pick_x"] = float("nan")
    depth = bytearray(rows[0]["obs_depth"])
    depth[0:2] = (60000).to_bytes(2, "little")  # 60 m: beyond the sensor
    rows[0]["obs_depth"] = bytes(depth)
    f.unlink()
    pq.write_table(pa.Table.from_pylist(rows, schema=S.TRANSITIONS), f)
    write_manifest(ds, json.loads((ds / S.MANIFEST_FILE).read_text()), changed=[f"{S.TRANSITIONS_DIR}/{f.name}"])
    problems = validate(ds)
    assert any(
        p.startswith(f"{f}: coverage_after: 1 value(s) outside [0.0, 1.2], first row 1: 2.6e+182") for p in problems
    ), problems
    assert any(p.startswith(f"{f}: pick_x: 1 value(s) not finite, first row 0") for p in problems), problems
    assert any(
        p.startswith(f"{f}: obs_depth: 1 row(s) with depths outside the sensor's 50..10000 mm") for p in problems
    ), problems
    assert len(problems) == 3


def test_a_dataset_from_before_file_hashes_is_valid_with_a_one_line_note(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    m = json.loads((ds / S.MANIFEST_FILE).read_text())
    del m[S.MANIFEST_FILES], m[S.MANIFEST_SHA256]
    (ds / S.MANIFEST_FILE).write_text(json.dumps(m, indent=1, sort_keys=True))
    r = cli("validate", ds)
    assert r.returncode == 0 and r.stdout.strip() == f"{ds}: valid"
    one_line(r.stderr, f"note: {ds / S.MANIFEST_FILE}: records no file hashes", "contents were not checked")
    assert check(ds)[0] == []
    label_with_oracle(ds)  # the next write records them
    assert S.MANIFEST_FILES in json.loads((ds / S.MANIFEST_FILE).read_text()) and check(ds) == ([], [])


# ---- output paths ------------------------------------------------------------------------------


def test_build_refuses_an_out_that_is_not_new_empty_or_a_dataset_and_leaves_it_byte_identical(run_dir, tmp_path):
    regular = tmp_path / "f" / "notes.txt"
    regular.parent.mkdir()
    regular.write_text("my notes")
    foreign = tmp_path / "mine" / "stuff"
    (foreign / "empty").mkdir(parents=True)
    (foreign / "photo.jpg").write_bytes(b"\xff\xd8 not a dataset")
    (foreign / "dirlink").symlink_to(tmp_path / "f", target_is_directory=True)
    os.mkfifo(foreign / "fifo")
    cases = [
        (
            regular,
            "exists and is not a directory; expected a new path, an empty directory or a dataset (with manifest.json)",
        ),
        (foreign, "holds files but is not a dataset (no manifest.json)"),
        (run_dir, "is a collection run directory (run.json), not a dataset"),
    ]
    for out, message in cases:
        before = snapshot(out)
        r = cli("build", run_dir, "--out", out)
        assert r.returncode == 1
        one_line(r.stderr, f"error: --out {out}: {message}")
        assert snapshot(out) == before  # nothing moved aside, hidden or deleted; no lock or staging beside it


def test_build_out_dot_and_a_read_only_or_immutable_dataset_are_one_line(run_dir, tmp_path):
    r = cli("build", run_dir, "--out", ".", cwd=tmp_path)
    assert r.returncode == 1
    one_line(r.stderr, "error: --out .: is the current directory (or holds it)", f"--out {tmp_path.name}")
    assert not any(tmp_path.iterdir())
    ds = tmp_path / "ds"
    build([sorted((run_dir / "episodes").glob("*.mcap"))[0]], ds, ["test"])
    if subprocess.run(["chattr", "+i", str(ds)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i (an immutable directory) is not available here")
    try:
        before = snapshot(ds)
        r = cli("build", run_dir, "--out", ds)
        assert r.returncode == 1
        one_line(r.stderr, f"error: {ds}: writing ", "Operation not permitted", "unchanged")
        assert snapshot(ds) == before and not list(tmp_path.glob(".ds.building-*"))
    finally:
        subprocess.run(["chattr", "-i", str(ds)])


def test_stale_staging_of_stopped_writers_is_removed_and_a_half_swapped_version_put_back(run_dir, tmp_path, capsys):
    ds = tmp_path / "ds"
    build([sorted((run_dir / "episodes").glob("*.mcap"))[0]], ds, ["test"])
    good = files(ds)
    # A real build, caught mid-write and killed: its staging directory stays behind.
    victim = start("build", run_dir, "--out", ds)
    wait_for_lock(tmp_path / ".ds.lock", victim.pid)
    staging = tmp_path / f".ds.building-{victim.pid}"
    deadline = time.time() + 60
    while not staging.exists() and victim.poll() is None and time.time() < deadline:
        time.sleep(0.002)
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait()
    assert staging.exists(), "the build finished before it could be stopped"
    assert files(ds) == good  # the dataset as it was
    dead = subprocess.Popen(["true"])
    dead.wait()
    export_staging = tmp_path / f".ds.exporting-{dead.pid}"
    (export_staging / "meta").mkdir(parents=True)
    capsys.readouterr()
    r = build([run_dir], ds, ["test"])
    err = capsys.readouterr().err
    assert (
        f"removed {staging}: the staging directory of a build, label or DAgger round (pid {victim.pid}) "
        "that was stopped" in err
    )
    assert f"removed {export_staging}: the staging directory of an export (pid {dead.pid})" in err
    assert not staging.exists() and not export_staging.exists() and r["episodes"] == 3 and validate(ds) == []

    # A swap stopped between its two renames: the old version is at .ds.old-PID and nothing at ds.
    old = tmp_path / f".ds.old-{dead.pid}"
    os.replace(ds, old)
    kept = files(old)
    r = build([run_dir], ds, ["test"])
    assert f"restored {ds} from {old.name}" in capsys.readouterr().err
    rewritten = (S.MANIFEST_FILE, S.EPISODES_FILE)  # every build writes these anew
    assert r["added"] == 0 and {k: v for k, v in files(ds).items() if k not in rewritten} == {
        k: v for k, v in kept.items() if k not in rewritten
    }
    assert not old.exists() and validate(ds) == []


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (a private tmpfs for a full disk)")
def test_a_full_disk_during_a_build_is_one_line_and_the_dataset_is_unchanged(run_dir, tmp_path):
    """A 400 kB tmpfs in a private mount namespace: the first episode fits, all three do not."""
    disk = tmp_path / "disk"
    disk.mkdir()
    script = (
        "import hashlib, subprocess, sys\n"
        "from pathlib import Path\n"
        "ds = Path(sys.argv[1]) / 'ds'\n"
        "run = lambda *s: subprocess.run([sys.executable, '-m', 'datasets', 'build', *s, '--out', str(ds)], "
        "capture_output=True, text=True)\n"
        "first = run(sys.argv[2])\n"
        "assert first.returncode == 0, first.stderr\n"
        "files = lambda: {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(ds.rglob('*')) "
        "if p.is_file()}\n"
        "before = files()\n"
        "full = run(sys.argv[3])\n"
        "print(full.returncode)\n"
        "print(full.stderr.strip())\n"
        "print(files() == before, sorted(p.name for p in ds.parent.iterdir()))\n"
    )
    first_log = sorted((run_dir / "episodes").glob("*.mcap"))[0]
    cmd = [
        "unshare",
        "-rm",
        "sh",
        "-c",
        'mount -t tmpfs -o size=400k tmpfs "$1" && shift && exec "$@"',
        "sh",
        str(disk),
        sys.executable,
        "-c",
        script,
        str(disk),
        str(first_log),
        str(run_dir),
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=ENV)
    if r.returncode != 0 and "mount" in r.stderr:
        pytest.skip(f"no private tmpfs here: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    rc, message, unchanged = r.stdout.strip().splitlines()
    assert rc == "1"
    one_line(message, f"error: {disk / 'ds'}: writing ", "the disk is full (no space left on device)", "unchanged")
    assert unchanged == "True ['.ds.lock', 'ds']"  # the good dataset as it was, no staging left


# ---- one-line errors ---------------------------------------------------------------------------


def test_info_and_export_of_a_corrupt_dataset_are_one_line(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    broken = tmp_path / "broken"
    shutil.copytree(ds, broken)
    (broken / S.EPISODES_FILE).write_bytes(b"\0" * 64)
    r = cli("info", broken)
    assert r.returncode == 1
    one_line(r.stderr, f"error: {broken / S.EPISODES_FILE}: unreadable as Parquet")
    r = cli("export", broken, "--format", "lerobot", "--out", tmp_path / "lr")
    assert r.returncode == 1
    one_line(r.stderr, f"error: {broken / S.EPISODES_FILE}: content differs from its sha256 in manifest.json")
    flipped = tmp_path / "flipped"
    shutil.copytree(ds, flipped)
    f = sorted((flipped / S.TRANSITIONS_DIR).glob("*.parquet"))[1]
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x10
    f.write_bytes(bytes(data))
    r = cli("export", flipped, "--format", "lerobot", "--out", tmp_path / "lr")
    assert r.returncode == 1
    one_line(
        r.stderr,
        f"error: {f}: content differs from its sha256 in manifest.json",
        f"python -m datasets validate {flipped}",
    )
    (flipped / S.MANIFEST_FILE).write_text("{not json")
    r = cli("info", flipped)
    assert r.returncode == 1
    one_line(r.stderr, f"error: {flipped / S.MANIFEST_FILE}: unreadable manifest")
    assert not (tmp_path / "lr").exists() and not list(tmp_path.glob(".lr.exporting-*"))
