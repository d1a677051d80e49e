"""`python -m evaluate flatten|report` on the real simulated cell, small: 2 trials of 3 actions (with --video)."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--trials", "2", "--max-actions", "3", "primitives.crumple_drops=2"]


def evaluate(*args, timeout=600):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run([sys.executable, "-m", "evaluate", *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate") / "eval"
    cmd = ["flatten", "--policies", "rand,aep", *SMALL, "--workers", "2", "--out", out, "--video"]
    r = evaluate(*cmd)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, cmd, r


def test_flatten_pairs_trials_across_algorithms_and_writes_results_table_and_logs(evaluation, tmp_path):
    out, _, r = evaluation
    got = rows(out / "results.csv")
    assert [(x["algorithm"], x["trial"]) for x in got] == [("rand", "0"), ("rand", "1"), ("aep", "0"), ("aep", "1")]
    by = {(x["algorithm"], int(x["trial"])): x for x in got}
    for i in range(2):  # trial i of every algorithm starts from the same seeded crumple
        assert by["rand", i]["start_coverage"] == by["aep", i]["start_coverage"]
        assert by["rand", i]["start_coverage_px"] == by["aep", i]["start_coverage_px"]
    assert by["rand", 0]["start_coverage"] != by["rand", 1]["start_coverage"]
    for x in got:
        assert 1 <= int(x["actions"]) <= 3 and x["threshold"] == "coverage>=0.96"
        assert float(x["start_coverage"]) <= float(x["max_coverage"]) and float(x["final_coverage"]) <= float(x["max_coverage"])
        assert (x["reached"] == "true") == (x["actions_to_threshold"] != "") == (x["ended"] == "goal")
        assert (out / x["log"]).is_file() and float(x["sim_seconds"]) > 0 and float(x["wall_seconds"]) > 0

    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 4 and table.schema.field("reached").type == "bool"
    assert table.column("start_coverage").to_pylist() == [float(x["start_coverage"]) for x in got]

    md = (out / "table.md").read_text()
    assert "| `rand` | RAND |" in md and "| `aep` | AEP |" in md
    assert "55.0 ± 6.0" in md and "55.3 ± 5.5" in md  # the paper's Table 1 maximum coverage of RAND and AEP
    assert (out / "coverage.png").stat().st_size > 1000

    # --video: o_0..o_T of each trial at 2 fps, the frames as wide as the camera image
    import cv2

    from collect.log import decode_png, read_rgb_png

    for x in got:
        video = cv2.VideoCapture(str(out / "videos" / x["algorithm"] / f"trial-{x['trial']}.mp4"))
        frames = []
        while True:
            ok, frame = video.read()
            if not ok:
                break
            frames.append(frame)
        assert len(frames) == int(x["actions"]) + 1 and video.get(cv2.CAP_PROP_FPS) == 2.0
        o_0 = decode_png(read_rgb_png(out / x["log"], 0))
        assert frames[0].shape[1] == o_0.shape[1] and frames[0].shape[0] > o_0.shape[0] and frames[0].std() > 10  # a text banner above o_t
    assert "videos: 4 in videos/ (4 made now)" in r.stdout

    run = json.loads((out / "run.json").read_text())
    assert run["policies"] == ["rand", "aep"] and run["trials"] == 2 and run["max_actions"] == 3 and run["seed"] == 0
    assert run["threshold"]["rule"] == "fraction" and run["overrides"] == ["primitives.crumple_drops=2"]
    assert run["machine"]["cpu_count"] and run["git_commit"] and run["foldcell_version"]

    # the trials are collection-stage episodes: the datasets stage builds on them as on any run
    ds = tmp_path / "ds"
    b = subprocess.run([sys.executable, "-m", "datasets", "build", str(out / "logs" / "aep"), "--out", str(ds)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert b.returncode == 0, b.stderr[-2000:]
    assert "now 2 episodes" in b.stdout


def test_rerunning_resumes_without_rerunning_trials_and_report_rebuilds_the_same_results(evaluation):
    out, cmd, _ = evaluation
    logs = sorted((out / "logs").rglob("*.mcap"))
    assert len(logs) == 4
    before = {p: p.stat().st_mtime_ns for p in logs}
    csv_before = (out / "results.csv").read_bytes()
    r = evaluate(*cmd)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "0 run now" in r.stdout
    assert {p: p.stat().st_mtime_ns for p in logs} == before
    assert (out / "results.csv").read_bytes() == csv_before
    (out / "results.csv").unlink()
    r = evaluate("report", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "results.csv").read_bytes() == csv_before
    # another protocol in the same directory is refused by name
    r = evaluate("flatten", "--policies", "rand", "--trials", "3", "--max-actions", "3", "primitives.crumple_drops=2", "--out", out)
    assert r.returncode == 2 and "trials: 2 on disk vs 3 now" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_learned_policy_without_its_checkpoint_is_refused_by_name_before_anything_runs(tmp_path):
    out = tmp_path / "eval"
    r = evaluate("flatten", "--policies", "rand,lp0ap1", *SMALL, "--out", out)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: lp0ap1: a learned policy needs its checkpoint: add ckpt.lp0ap1=PATH (a training run's checkpoint)"]
    assert not out.exists()
    r = evaluate("flatten", "--policies", "rand,nope", "--out", out)
    assert r.returncode == 2 and "'nope' is not a policy" in r.stderr and not out.exists()
    r = evaluate("flatten", "--policies", "rand", "--trials", "0", "--out", out)
    assert r.returncode == 2 and "--trials=0" in r.stderr and not out.exists()


def test_a_learned_policy_runs_from_its_ckpt_argument_with_the_pixel_threshold(tmp_path):
    """An untrained pick FCN checkpoint (ResNet-18, 64 px): the ckpt.<name>=PATH plumbing and --threshold-px."""
    torch = pytest.importorskip("torch")
    from train.models import HeatmapFCN

    torch.manual_seed(0)
    net = HeatmapFCN(1, "resnet18", None).eval()
    ckpt = tmp_path / "pick.ckpt"
    meta = {"model": "pick_fcn", "net": {"_target_": "train.models.HeatmapFCN", "out_channels": 1, "backbone": "resnet18", "pretrained": None},
            "resolution": 64, "crop": 320}
    torch.save({"state_dict": {f"model.{k}": v for k, v in net.state_dict().items()}, "foldcell": meta}, ckpt)
    out = tmp_path / "eval"
    r = evaluate("flatten", "--policies", "lp0ap1", "--trials", "1", "--max-actions", "2", "--threshold-px", "45000",
                 "primitives.crumple_drops=2", f"ckpt.lp0ap1={ckpt}", "--workers", "1", "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = rows(out / "results.csv")
    assert row["algorithm"] == "lp0ap1" and row["threshold"] == "coverage_px>=45000" and 1 <= int(row["actions"]) <= 2
    assert (row["reached"] == "true") == (int(row["max_coverage_px"]) >= 45000)
    run = json.loads((out / "run.json").read_text())
    assert run["ckpt"] == {"lp0ap1": str(ckpt)} and run["algorithms"]["lp0ap1"]["policy"]["ckpt"] == str(ckpt)
    assert "| `lp0ap1` | LP0AP1 |" in (out / "table.md").read_text()
