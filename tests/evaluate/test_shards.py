"""Scale-out through Hydra's submitit launcher (submitit_local here; submitit_slurm on a cluster):
`--shards 2` runs trials i % 2 == k as job k into one evaluation directory, and gives what a
single-machine run gives. Real sim, tiny: RAND, 2 trials of 2 actions."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CLOCKS = ("wall_seconds", "policy_seconds", "wall_s_per_action", "policy_s_per_action")  # this machine's clock, per run
SMALL = ["flatten", "--policies", "rand", "--trials", "2", "--max-actions", "2", "primitives.crumple_drops=2"]


def evaluate(*args, timeout=600):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", "evaluate", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [
            {k: v for k, v in r.items() if k not in CLOCKS} for r in csv.DictReader(f)
        ]  # wall clock: never the same twice


def trial(path: Path) -> list:
    """What a trial log holds, but its code version (git commit and dirty flag, which other work in the checkout
    may change)."""
    from collect.recording.log import read_episode

    ep = read_episode(path, salvage=False)
    meta = {k: v for k, v in ep.metadata.items() if k not in ("git_commit", "git_dirty")}
    return [meta, ep.summary] + [
        (s.action, s.record, s.observation.rgb_png, s.next_observation.rgb_png, s.next_observation.depth_u16)
        for s in ep.steps
    ]


def test_two_submitit_shards_write_one_directory_that_reports_as_a_single_machine_run(tmp_path):
    sharded, single = tmp_path / "sharded", tmp_path / "single"
    cmd = [
        *SMALL,
        "--workers",
        "1",
        "--shards",
        "2",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=10",
        "--out",
        sharded,
    ]
    r = evaluate(*cmd)
    assert r.returncode == 0, r.stderr[-3000:]
    r = evaluate(*SMALL, "--workers", "2", "--out", single)
    assert r.returncode == 0, r.stderr[-3000:]

    assert rows(sharded / "results.csv") == rows(single / "results.csv")
    for name in (
        "coverage_vs_time.png",
        "coverage_vs_time.svg",
        "filmstrip-rand.png",
    ):  # from the logs alone: the same bytes
        assert (sharded / name).read_bytes() == (single / name).read_bytes(), name
    for i in range(2):
        name = f"logs/rand/episodes/episode-{i:06d}.mcap"
        assert trial(sharded / name) == trial(single / name)
    logs = sharded / "logs" / "rand"
    assert (logs / "run.json").read_bytes() == (single / "logs" / "rand" / "run.json").read_bytes()
    # each shard ran its own trial (i % 2) and kept its own timings file; run.json is the coordinator's alone
    for k in range(2):
        (line,) = (logs / f"trials.shard-{k}-of-2.jsonl").read_text().splitlines()
        assert json.loads(line)["trial"] == k
    assert not (logs / "trials.jsonl").exists()
    assert len(list((sharded / "shards").glob("*/shard-[01]"))) == 2  # Hydra's job directories of the two shards
    run = json.loads((sharded / "run.json").read_text())
    assert run["policies"] == ["rand"] and "--shards" in run["command"]

    before = (sharded / "results.csv").read_bytes()
    (sharded / "results.csv").unlink()
    r = evaluate("report", sharded)
    assert r.returncode == 0 and (sharded / "results.csv").read_bytes() == before  # wall_seconds from the shards' files
    r = evaluate(*cmd)  # nothing left to run: no launch
    assert r.returncode == 0 and "0 run now" in r.stdout, r.stderr[-2000:]
    assert len(list((sharded / "shards").glob("launch-*.log"))) == 1


def test_launcher_settings_without_shards_a_bad_shard_count_and_an_unknown_launcher_are_refused(tmp_path):
    r = evaluate(*SMALL, "hydra/launcher=submitit_local", "--out", tmp_path / "a")
    assert r.returncode == 2 and "hydra/launcher=submitit_local: Hydra launcher settings go with --shards K" in r.stderr
    r = evaluate(*SMALL, "--shards", "0", "--out", tmp_path / "b")
    assert r.returncode == 2 and "--shards=0" in r.stderr
    r = evaluate(*SMALL, "--shards", "2", "hydra/launcher=nolauncher", "--out", tmp_path / "c")
    assert (
        r.returncode == 2
        and "Could not find 'hydra/launcher/nolauncher'" in r.stderr
        and len(r.stderr.strip().splitlines()) == 1
    )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists() and not (tmp_path / "c").exists()
