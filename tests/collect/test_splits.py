"""Start-state splits on the real cell: collection (train) and evaluation (test) never share a start,
trials stay paired within a split, and provenance follows the data into the dataset's manifest."""

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from collect.recording.log import read_episode
from collect.recording.splits import SPLITS, SplitError, check_split, start_rng

ROOT = Path(__file__).resolve().parents[2]
FAST = ["primitives.crumple_drops=2"]
# Every episode takes its one action, so each logs its start (a light crumple can start above C).
NEVER_FLAT_COLLECT, NEVER_FLAT_EVALUATE = ["--no-stop-at-flat"], ["--threshold-px", 10**7]


def run(module: str, *args, timeout=600):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", module, *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def start_hashes(episodes: Path) -> dict[int, str]:
    """Episode index -> sha256 of its initial cloth state (every vertex position, as logged)."""
    out = {}
    for f in sorted(episodes.glob("episode-*.mcap")):
        ep = read_episode(f, salvage=False)
        vertices = np.ascontiguousarray(ep.steps[0].observation.sim["vertices"], "<f8")
        out[int(ep.metadata["episode_index"])] = hashlib.sha256(vertices.tobytes()).hexdigest()
    return out


def test_every_split_draws_its_own_stream_and_unknown_names_are_refused():
    firsts = {
        (split, seed, i): start_rng(split, seed, i).integers(2**63)
        for split in SPLITS
        for seed in range(20)
        for i in range(20)
    }
    assert len(set(firsts.values())) == len(firsts)  # no two (split, seed, i) share a stream, whatever the seeds
    assert start_rng("test", 3, 4).integers(2**63) == start_rng("test", 3, 4).integers(2**63)
    with pytest.raises(SplitError, match=r"--split='holdout': unknown split; expected one of train, val, test"):
        check_split("holdout")


@pytest.fixture(scope="module")
def collected_and_evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("splits")
    train_run, test_run, evaluation = root / "rand-train", root / "rand-test", root / "eval"
    for out, extra in ((train_run, []), (test_run, ["--split", "test"])):
        r = run(
            "collect",
            "rand",
            "--n",
            3,
            "--reset-every",
            1,
            "--workers",
            2,
            "--out",
            out,
            *NEVER_FLAT_COLLECT,
            *extra,
            *FAST,
        )
        assert r.returncode == 0, r.stderr[-3000:]
    r = run(
        "evaluate",
        "flatten",
        "--policies",
        "rand,aep",
        "--trials",
        3,
        "--max-actions",
        1,
        "--workers",
        2,
        "--out",
        evaluation,
        *NEVER_FLAT_EVALUATE,
        *FAST,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return train_run, test_run, evaluation


def test_default_collection_and_default_evaluation_share_no_start_and_trials_stay_paired(collected_and_evaluated):
    train_run, test_run, evaluation = collected_and_evaluated
    assert json.loads((train_run / "run.json").read_text())["split"] == "train"
    assert json.loads((evaluation / "run.json").read_text())["protocol"]["split"] == "test"
    with open(evaluation / "results.csv", newline="") as f:
        assert {row["split"] for row in csv.DictReader(f)} == {"test"}
    collected = start_hashes(train_run / "episodes")
    rand, aep = (
        start_hashes(evaluation / "logs" / "rand" / "episodes"),
        start_hashes(evaluation / "logs" / "aep" / "episodes"),
    )
    assert sorted(collected) == sorted(rand) == sorted(aep) == [0, 1, 2]
    assert not set(collected.values()) & set(
        rand.values()
    )  # episode i of the data is never trial i (or any trial) of the tables
    assert rand == aep  # within the test split, trial i of every algorithm starts from the same crumple
    assert len(set(rand.values())) == 3
    # The split alone separates them: collecting from the test split reproduces the evaluation's starts.
    assert start_hashes(test_run / "episodes") == rand
    assert read_episode(next((train_run / "episodes").glob("*.mcap")), salvage=False).metadata["split"] == "train"


def test_a_dataset_records_the_splits_of_its_logs(collected_and_evaluated, tmp_path):
    train_run, test_run, _ = collected_and_evaluated
    r = run("datasets", "build", train_run, "--out", tmp_path / "data")
    assert r.returncode == 0, r.stderr[-3000:]
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["splits"] == ["train"] and {s["split"] for s in manifest["sources"]} == {"train"}
    r = run("datasets", "build", test_run, "--out", tmp_path / "data")  # a second run, from another split
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / "data" / "manifest.json").read_text())["splits"] == ["test", "train"]
    r = run("datasets", "info", tmp_path / "data")
    assert r.returncode == 0 and "start-state splits of its logs: test, train" in r.stdout


@pytest.mark.parametrize(
    "module,args",
    [
        ("collect", ["rand", "--n", "2", "--split", "holdout"]),
        ("evaluate", ["flatten", "--policies", "rand", "--trials", "1", "--split", "holdout"]),
        ("evaluate", ["calibrate", "--crumples", "1", "--split", "holdout"]),
        ("datasets", ["dagger", "--round", "0", "--policy", "rand", "--n", "2", "--split", "holdout"]),
    ],
)
def test_an_unknown_split_is_refused_by_every_command_naming_the_choices_before_anything_is_written(
    module, args, tmp_path
):
    out = tmp_path / "out"
    r = run(module, *args, "--out", out)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "--split='holdout': unknown split; expected one of train, val, test" in r.stderr
    assert not out.exists()
