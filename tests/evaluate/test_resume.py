"""An evaluation killed with -9 takes its workers with it and resumes to the same trials, whatever the worker count:
the trials finished before the kill are not run again, and results.csv is an unbroken run's."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["flatten", "--policies", "rand", "--trials", "3", "--max-actions", "4", "primitives.crumple_drops=2"]
CLOCK = {"wall_seconds", "wall_s_per_action", "policy_seconds", "policy_s_per_action"}  # this machine's clock


def evaluate(*args, wait=True):
    cmd = [sys.executable, "-m", "evaluate", *map(str, args)]
    env = {**os.environ, "MUJOCO_GL": "egl", "TQDM_DISABLE": "1"}
    if not wait:
        return subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True
        )
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def logs(out: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((out / "logs" / "rand" / "episodes").glob("*.mcap"))
    }


def results(out: Path) -> list[dict]:
    import csv

    with open(out / "results.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in CLOCK} for r in csv.DictReader(f)]


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


def test_kill_minus_nine_mid_run_then_rerun_gives_the_single_worker_runs_trials(tmp_path):
    ref = tmp_path / "ref"
    evaluate(*ARGS, "--workers", "1", "--out", ref)
    out = tmp_path / "killed"
    p = evaluate(*ARGS, "--workers", "2", "--out", out, wait=False)
    episodes = out / "logs" / "rand" / "episodes"
    deadline = time.time() + 300
    while time.time() < deadline and not list(episodes.glob("*.mcap")):
        time.sleep(0.2)
    workers = [
        int(c) for c in subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
    ]
    os.kill(p.pid, signal.SIGKILL)  # the main process only, mid-run: its workers must not simulate on
    p.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    assert len(workers) >= 2 and not any(_alive(w) for w in workers)
    assert list(episodes.glob("*.mcap")), "no trial finished before the kill"
    finished = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in episodes.glob("*.mcap")}
    r = evaluate(*ARGS, "--workers", "2", "--out", out)
    assert f"3 trials ({3 - len(finished)} run now" in r.stdout  # the finished trials are not run again ...
    assert {
        name: (p.stat().st_ino, p.stat().st_mtime_ns) for name, p in ((n, episodes / n) for n in finished)
    } == finished  # ... nor rewritten
    assert logs(out) == logs(ref) and len(logs(ref)) == 3  # byte-identical trial logs, 1 worker or 2, killed or not
    assert results(out) == results(ref)


def test_an_evaluation_written_with_the_old_module_paths_resumes_with_nothing_run_again(tmp_path):
    out = tmp_path / "eval"
    args = ["flatten", "--policies", "rand", "--trials", "1", "--max-actions", "1", "primitives.crumple_drops=1"]
    evaluate(*args, "--out", out)
    before = logs(out)
    for run_json in out.rglob("run.json"):  # as an older foldcell wrote them
        text = run_json.read_text().replace("collect.policies.baselines.RandomPolicy", "collect.policies.RandomPolicy")
        run_json.write_text(text.replace("collect.cell.sim.SimCell", "collect.sim.SimCell"))
    assert "collect.sim.SimCell" in (out / "run.json").read_text()
    r = evaluate(*args, "--out", out)
    assert "(0 run now" in r.stdout and logs(out) == before
