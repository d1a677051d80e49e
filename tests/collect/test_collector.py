"""Collection runs through the real CLI: workers, determinism, kill -9 and resume, refusals."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from side_by_side import side_by_side

from collect.recording.inspection import inspect_run
from collect.recording.log import read_episode

ROOT = Path(__file__).resolve().parents[2]
BASE = ["rand", "--n", "7", "--reset-every", "3", "--seed", "5", "primitives.crumple_drops=2"]


def run(*args, out, check=True, **kw):
    r = subprocess.run(
        [sys.executable, "-m", "collect", *args, "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        **kw,
    )
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


def hashes(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((out / "episodes").glob("*.mcap"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    r = run(*BASE, "--workers", "1", out=out)
    assert "7 transitions in 3 episodes" in r.stdout and "transitions/s" in r.stdout
    return out


def test_exactly_n_transitions_in_complete_episodes(reference):
    lengths = [len(read_episode(p).steps) for p in sorted((reference / "episodes").glob("*.mcap"))]
    assert lengths == [3, 3, 1]
    report = inspect_run(reference)
    assert report["transitions"] == 7 and report["crashed"] == [] and report["policies"]["rand"]["episodes"] == 3


def test_same_command_same_bytes_whatever_the_workers(reference, tmp_path):
    out = tmp_path / "two"
    run(*BASE, "--workers", "2", out=out)
    assert hashes(out) == hashes(reference)


def test_randomised_looks_are_the_same_bytes_whatever_the_workers_and_differ_per_episode(tmp_path):
    looks = ["rand", "--n", "4", "--reset-every", "2", "--seed", "5", "primitives.crumple_drops=1", "cell=sim_fast"]
    one, two = tmp_path / "one", tmp_path / "two"
    run(*looks, "cell.look.randomize=true", "--workers", "1", out=one)
    run(*looks, "cell.look.randomize=true", "--workers", "2", out=two)
    assert hashes(one) == hashes(two)
    episodes = [read_episode(p) for p in sorted((one / "episodes").glob("*.mcap"))]
    perceptions = [e.metadata["perception"] for e in episodes]
    assert len(set(perceptions)) == len(episodes)  # each episode's own colours, measured on its own look


def test_kill_minus_nine_then_rerun_resumes_to_the_same_episodes(reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "collect", *BASE, "--workers", "1", "--out", str(out)]
    main = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Wait until the second episode is being written, then kill its worker mid-episode.
        deadline = time.time() + 300
        part = out / "episodes" / "episode-000001.mcap.part"
        while not (part.exists() and part.stat().st_size > 50_000) and time.time() < deadline:
            time.sleep(0.05)
        assert part.exists(), "the run never reached its second episode"
        children = subprocess.run(["pgrep", "-P", str(main.pid)], capture_output=True, text=True).stdout.split()
        # The pool's workers, not multiprocessing's resource tracker.
        workers = [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert workers
        for pid in workers:
            os.kill(pid, signal.SIGKILL)
        _, err = main.communicate(timeout=120)
    finally:
        if main.poll() is None:
            main.kill()
    assert main.returncode == 1 and "worker died" in err
    first = out / "episodes" / "episode-000000.mcap"
    assert hashes(out)[first.name] == hashes(reference)[first.name]  # the complete file is intact
    assert part.exists() and read_episode(part).complete is False

    r = run(*BASE, "--workers", "1", out=out)
    assert "found crashed episode episode-000001.mcap.part" in r.stdout
    assert hashes(out) == hashes(reference)  # re-collected: exactly the episodes of an unbroken run
    report = inspect_run(out)
    assert report["transitions"] == 7
    assert len(report["crashed"]) == 1 and "crashed/" in report["crashed"][0]["file"]
    assert "re-collected" in (out / "collect.log").read_text()


def test_refuses_to_mix_runs_and_bad_input(reference, tmp_path):
    r = run(
        "rand",
        "--n",
        "7",
        "--reset-every",
        "3",
        "--seed",
        "6",
        "primitives.crumple_drops=2",
        out=reference,
        check=False,
    )
    assert r.returncode == 1 and "holds another run's logs" in r.stderr and "seed: 5 on disk vs 6 now" in r.stderr
    r = run("rand", "--n", "0", out=tmp_path / "x", check=False)
    assert r.returncode == 2 and "--n=0: expected a positive number" in r.stderr
    r = run("fling", "--n", "3", out=tmp_path / "x", check=False)
    assert r.returncode == 2 and "invalid choice: 'fling'" in r.stderr
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    r = run("rand", "--n", "3", out=blocker / "run", check=False)
    assert r.returncode == 1 and "cannot create the run directory" in r.stderr
    assert hashes(reference) and len(hashes(reference)) == 3  # nothing already complete was touched


def test_a_bad_config_value_is_refused_by_name_before_the_run_directory_exists(tmp_path):
    cases = [
        (("rand", "cell.garment.color=purple"), "bad-cell", "garment.color='purple': expected one of"),
        (("oracle", "policy.lookahead=-2"), "bad-policy", "policy.lookahead=-2: expected >= 0"),
        (("aep", "policy.recovery=no"), "bad-aep-1", "policy.recovery=no: expected true or false"),
        (("aep", "policy.k_far=abc"), "bad-aep-2", "policy.k_far=abc: expected a number"),
        (("aep", "policy.edge_band_px=2.5"), "bad-aep-3", "policy.edge_band_px=2.5: expected an integer"),
        (("lp0ap1", "--ckpt", str(tmp_path / "missing.ckpt")), "bad-ckpt", "missing.ckpt: no such checkpoint file"),
    ]
    results = side_by_side(
        lambda case: run(case[0][0], "--n", "3", *case[0][1:], out=tmp_path / case[1], check=False), cases
    )
    for (args, _, message), r in zip(cases, results):
        assert r.returncode == 1 and message in r.stderr, (args, r.stderr)
    assert not any(tmp_path.glob("bad-*"))


def test_a_worker_that_cannot_start_reports_why_with_its_first_episode():
    from collect.recording.collector import _init_worker, _run_in_worker, _worker
    from collect.recording.run_dir import CollectError

    spec = {
        "cell": {"_target_": "collect.cell.sim.SimCell", "garment": {"color": "purple"}},
        "policy": {},
        "primitives": {},
    }
    try:
        _init_worker(spec, None)
        with pytest.raises(CollectError, match="worker could not start: garment.color='purple'"):
            _run_in_worker(0, 3, "unused.mcap")
    finally:
        _worker.clear()


def test_help_lists_the_policies():
    r = subprocess.run([sys.executable, "-m", "collect", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0
    for name in ("rand", "aep", "drop", "inspect", "demo", "bench"):
        assert name in r.stdout
