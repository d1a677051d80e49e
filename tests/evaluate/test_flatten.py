"""`python -m evaluate flatten|report` on the real simulated cell, small: 2 trials of 3 actions (with --video)."""

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from random_models import random_checkpoint

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--trials", "2", "--max-actions", "3", "primitives.crumple_drops=2"]


OUTPUTS = [
    "results.csv",
    "results.parquet",
    "table.md",
    "table.csv",
    "summary.json",
    "coverage_vs_time.png",
    "coverage_vs_time.svg",
    "filmstrip-rand.png",
    "filmstrip-aep.png",
]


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
        assert float(x["start_coverage"]) <= float(x["max_coverage"]) and float(x["final_coverage"]) <= float(
            x["max_coverage"]
        )
        assert (x["reached"] == "true") == (x["ended"] == "goal")
        # actions to C: the first observation at C, or the maximum actions when never reached (the paper's convention)
        assert int(x["actions_to_threshold"]) == (int(x["actions"]) if x["reached"] == "true" else 3)
        assert (out / x["log"]).is_file() and float(x["sim_seconds"]) > 0 and float(x["wall_seconds"]) > 0
        n = int(x["actions"])  # per action: the sim clock, the wall clock, the policy's deciding time (trials.jsonl)
        assert (
            float(x["sim_s_per_action"]) == float(x["sim_seconds"]) / n
            and float(x["wall_s_per_action"]) == float(x["wall_seconds"]) / n
        )
        assert 0 < float(x["policy_s_per_action"]) == float(x["policy_seconds"]) / n and float(
            x["policy_seconds"]
        ) < float(x["wall_seconds"])

    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 4 and table.schema.field("reached").type == "bool"
    assert table.column("start_coverage").to_pylist() == [float(x["start_coverage"]) for x in got]

    md = (out / "table.md").read_text()
    assert "| `rand` | RAND |" in md and "| `aep` | AEP |" in md
    assert "55.0 ± 6.0" in md and "55.3 ± 5.5" in md  # the paper's Table 1 maximum coverage of RAND and AEP
    # the paired comparison with the reference (the first listed): per-trial differences, from results.csv
    import numpy as np

    d_cov = (
        np.array([float(by["aep", i]["max_coverage"]) - float(by["rand", i]["max_coverage"]) for i in range(2)]) * 100
    )
    assert "## Paired comparison with `rand`" in md and "| `rand` | reference | — | — |" in md
    assert f"| `aep` | 2 | {d_cov.mean():+.1f} ± {d_cov.std():.1f} [" in md  # then its bootstrap interval

    table = rows(out / "table.csv")  # table.md as data
    assert (
        [t["algorithm"] for t in table] == ["rand", "aep"]
        and table[0]["paper_row"] == "RAND"
        and table[1]["paper_max_coverage_mean"] == "0.553"
    )
    assert (
        float(table[1]["d_max_coverage_mean"]) == pytest.approx(d_cov.mean() / 100)
        and table[1]["reference"] == "rand"
        and table[1]["pairs"] == "2"
    )
    assert float(table[0]["max_coverage_mean"]) == pytest.approx(
        np.mean([float(by["rand", i]["max_coverage"]) for i in range(2)])
    )

    summary = json.loads((out / "summary.json").read_text())
    assert summary["git_commit"] and summary["log_git_commits"] and summary["config"]["protocol"]["max_actions"] == 3
    assert summary["config"]["algorithms"]["aep"]["policy"]["_target_"].endswith("EdgePullPolicy.for_cell")
    assert (
        [t["algorithm"] for t in summary["table"]] == ["rand", "aep"]
        and len(summary["trials"]) == 4
        and summary["unreadable"] == []
    )
    for name in ("rand", "aep"):  # policy time against the simulated action's, per action
        perf = summary["performance"][name]
        assert 0 < perf["policy_s_per_action"] < perf["wall_s_per_action"] and perf["sim_s_per_action"] > 0
        assert perf["policy_share_of_sim"] == pytest.approx(perf["policy_s_per_action"] / perf["sim_s_per_action"])
    # the end of the run: a line per algorithm and its performance
    assert "\n  rand: 2/2 trials, max coverage " in r.stdout and "; vs rand (paired, n=2): Δ coverage " in r.stdout
    assert "\n  aep: policy " in r.stdout and " vs simulated action " in r.stdout

    # the figure: coverage against actions and against the sim clock, PNG and SVG (matplotlib); the median trials'
    # filmstrips
    import cv2

    png = cv2.imread(str(out / "coverage_vs_time.png"))
    assert png.shape[1] > 2 * png.shape[0] and png.std() > 10  # two panels side by side
    assert (out / "coverage_vs_time.svg").read_text().count("<svg") == 1
    for name in ("rand", "aep"):
        strip = cv2.imread(str(out / f"filmstrip-{name}.png"))
        assert strip.shape[1] > 4 * strip.shape[0]  # o_0 .. o_T side by side

    # --video: o_0..o_T of each trial at 2 fps, the frames as wide as the camera image
    from collect.recording.log import decode_png, read_rgb_png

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
        assert (
            frames[0].shape[1] == o_0.shape[1] and frames[0].shape[0] > o_0.shape[0] and frames[0].std() > 10
        )  # a text banner above o_t
    assert "videos: 4 in videos/ (4 made now)" in r.stdout

    run = json.loads((out / "run.json").read_text())
    assert run["policies"] == ["rand", "aep"] and run["trials"] == 2 and run["max_actions"] == 3 and run["seed"] == 0
    assert run["threshold"]["rule"] == "fraction" and run["overrides"] == ["primitives.crumple_drops=2"]
    assert run["machine"]["cpu_count"] and run["git_commit"] and run["foldcell_version"]

    # the trials are collection-stage episodes: the datasets stage builds on them as on any run
    ds = tmp_path / "ds"
    b = subprocess.run(
        [sys.executable, "-m", "datasets", "build", str(out / "logs" / "aep"), "--out", str(ds)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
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
    outputs = {n: (out / n).read_bytes() for n in OUTPUTS}
    for n in OUTPUTS:
        (out / n).unlink()
    r = evaluate("report", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert {n: (out / n).read_bytes() for n in OUTPUTS} == outputs  # every output, byte for byte, from the logs alone
    # another protocol in the same directory is refused by name
    r = evaluate(
        "flatten",
        "--policies",
        "rand",
        "--trials",
        "3",
        "--max-actions",
        "3",
        "primitives.crumple_drops=2",
        "--out",
        out,
    )
    assert r.returncode == 2 and "trials: 2 on disk vs 3 now" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_learned_policy_without_its_checkpoint_is_refused_by_name_before_anything_runs(tmp_path):
    out = tmp_path / "eval"
    r = evaluate("flatten", "--policies", "rand,lp0ap1", *SMALL, "--out", out)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "error: lp0ap1: a learned policy needs its checkpoint: add ckpt.lp0ap1=PATH (a training run's checkpoint)"
    ]
    assert not out.exists()
    r = evaluate("flatten", "--policies", "rand,nope", "--out", out)
    assert r.returncode == 2 and "'nope' is not a policy" in r.stderr and not out.exists()
    r = evaluate("flatten", "--policies", "rand", "--trials", "0", "--out", out)
    assert r.returncode == 2 and "--trials=0" in r.stderr and not out.exists()


def test_a_learned_policy_runs_from_its_ckpt_argument_with_the_pixel_threshold(tmp_path):
    """An untrained pick FCN checkpoint (ResNet-18, 64 px): the ckpt.<name>=PATH plumbing and --threshold-px."""
    ckpt = random_checkpoint(tmp_path / "pick.ckpt")
    out = tmp_path / "eval"
    r = evaluate(
        "flatten",
        "--policies",
        "lp0ap1",
        "--trials",
        "1",
        "--max-actions",
        "2",
        "--threshold-px",
        "45000",
        "primitives.crumple_drops=2",
        f"ckpt.lp0ap1={ckpt}",
        "--workers",
        "1",
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = rows(out / "results.csv")
    assert row["algorithm"] == "lp0ap1" and row["threshold"] == "coverage_px>=45000" and 1 <= int(row["actions"]) <= 2
    assert (row["reached"] == "true") == (int(row["max_coverage_px"]) >= 45000)
    run = json.loads((out / "run.json").read_text())
    assert run["ckpt"] == {"lp0ap1": str(ckpt)} and run["algorithms"]["lp0ap1"]["policy"]["ckpt"] == str(ckpt)
    # A checkpoint that records no dataset (as older runs' do) is evaluated, its row marked.
    assert run["algorithms"]["lp0ap1"]["checkpoint"]["provenance"] == "unknown"
    assert "| `lp0ap1` (provenance unknown) | LP0AP1 |" in (out / "table.md").read_text()


def test_report_leaves_out_a_damaged_trial_log_naming_it_and_builds_the_rest(evaluation, tmp_path):
    out = tmp_path / "eval"
    shutil.copytree(evaluation[0], out)
    truncated, zeroed = (
        out / "logs" / "aep" / "episodes" / "episode-000001.mcap",
        out / "logs" / "rand" / "episodes" / "episode-000000.mcap",
    )
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    zeroed.write_bytes(bytes(zeroed.stat().st_size))
    r = evaluate("report", out)
    assert r.returncode == 0, r.stderr[-3000:]
    warnings = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert (
        len(warnings) == 2
        and "warning: aep trial 1: logs/aep/episodes/episode-000001.mcap is unreadable (" in warnings[1]
    )
    assert warnings[0].startswith("warning: rand trial 0: logs/rand/episodes/episode-000000.mcap is unreadable (")
    assert [(x["algorithm"], x["trial"]) for x in rows(out / "results.csv")] == [("rand", "1"), ("aep", "0")]
    md = (out / "table.md").read_text()
    assert (
        "| `rand` | RAND | 1/2 |" in md
        and "Unreadable trial logs, left out of this table: `logs/rand/episodes/episode-000000.mcap`" in md
    )
    summary = json.loads((out / "summary.json").read_text())
    assert [(u["algorithm"], u["trial"]) for u in summary["unreadable"]] == [("rand", 0), ("aep", 1)]
    assert [t["unreadable"] for t in summary["table"]] == [1, 1] and (out / "filmstrip-aep.png").is_file()


def test_reference_picks_the_row_of_the_paired_comparison_and_is_kept(evaluation, tmp_path):
    out = tmp_path / "eval"
    shutil.copytree(evaluation[0], out)
    _, cmd, _ = evaluation
    again = [
        out if a == evaluation[0] else a for a in cmd if a != "--video"
    ]  # the same command on the copy: nothing left to run
    r = evaluate(*again, "--reference", "nope")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: --reference=nope: not an algorithm of this evaluation (rand, aep)"
    ]
    r = evaluate(*again, "--reference", "aep")
    assert r.returncode == 0 and "0 run now" in r.stdout, r.stderr[-2000:]
    md = (out / "table.md").read_text()
    assert "## Paired comparison with `aep`" in md and "| `aep` | reference | — | — |" in md and "| `rand` | 2 | " in md
    assert json.loads((out / "run.json").read_text())["reference"] == "aep"
    r = evaluate(*again)  # kept on a re-run without --reference, and by report
    assert r.returncode == 0 and "## Paired comparison with `aep`" in (out / "table.md").read_text()
    assert evaluate("report", out).returncode == 0 and (out / "table.md").read_text() == md
    assert [t["reference"] for t in rows(out / "table.csv")] == ["aep", "aep"]


def test_a_checkpoint_trained_on_the_evaluated_split_is_refused_unless_overlap_is_allowed_and_then_marked(tmp_path):
    torch = pytest.importorskip("torch")
    from train.checkpoints import network_weights, weights_sha256
    from train.models import HeatmapFCN

    torch.manual_seed(0)
    state = {f"model.{k}": v for k, v in HeatmapFCN(1, "resnet18", None).state_dict().items()}
    meta = {
        "model": "pick_fcn",
        "net": {"out_channels": 1, "backbone": "resnet18", "pretrained": None},
        "resolution": 64,
        "crop": 320,
        "weights_sha256": weights_sha256(network_weights(state)),
        "dataset": {"path": str(tmp_path / "data"), "manifest_sha256": "0" * 64, "splits": ["test", "train"]},
    }
    ckpt = tmp_path / "pick.ckpt"
    torch.save({"state_dict": state, "foldcell": meta}, ckpt)
    out = tmp_path / "eval"
    args = [
        "flatten",
        "--policies",
        "lp0ap1",
        "--trials",
        "1",
        "--max-actions",
        "1",
        "primitives.crumple_drops=2",
        f"ckpt.lp0ap1={ckpt}",
        "--workers",
        "1",
        "--out",
        out,
    ]
    r = evaluate(*args)
    assert r.returncode == 2 and not out.exists(), r.stderr[-2000:]
    assert f"ckpt.lp0ap1={ckpt}: trained on the 'test' split" in r.stderr and "--allow-overlap" in r.stderr
    r = evaluate(*args, "--allow-overlap")
    assert r.returncode == 0, r.stderr[-3000:]
    record = json.loads((out / "run.json").read_text())["algorithms"]["lp0ap1"]["checkpoint"]
    assert (
        record["overlap"] is True
        and record["splits"] == ["test", "train"]
        and record["file_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    )
    assert "| `lp0ap1` (trained on test, train: overlap allowed) | LP0AP1 |" in (out / "table.md").read_text()
