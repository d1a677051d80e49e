"""`python -m evaluate ablations` on the real simulated cell, small: LP0AP1 from an untrained pick FCN
checkpoint (ResNet-18, 64 px, the training format), 4 variants x 2 trials x 1 action."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from random_models import random_checkpoint

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--trials", "2", "--max-actions", "1", "primitives.crumple_drops=2"]
VARIANTS = {
    "lp0ap1": ("LP0AP1", None),
    "lp0ap1-no_recovery": ("No Recovery", ("recovery", False)),
    "lp0ap1-no_recentering": ("No Recentering", ("recenter", False)),
    "lp0ap1-no_shrinking": ("No Shrinking", ("shrink", False)),
}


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
def ablation(tmp_path_factory):
    base = tmp_path_factory.mktemp("ablations")
    ckpt = random_checkpoint(base / "pick.ckpt")
    out = base / "eval"
    cmd = ["ablations", f"ckpt.lp0ap1={ckpt}", *SMALL, "--workers", "2", "--out", out]
    r = evaluate(*cmd)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, cmd, ckpt


def test_ablations_run_four_paired_variants_into_one_directory_with_table3_beside_the_papers(ablation):
    out, _, ckpt = ablation
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(VARIANTS)
    got = rows(out / "results.csv")
    assert [x["algorithm"] for x in got] == [v for v in VARIANTS for _ in range(2)]
    for i in ("0", "1"):  # trial i of every variant starts from the same seeded crumple
        assert len({x["start_coverage_px"] for x in got if x["trial"] == i}) == 1
    assert {x["start_coverage"] for x in got if x["trial"] == "0"} != {
        x["start_coverage"] for x in got if x["trial"] == "1"
    }

    from collect.recording.log import episode_summary

    run = json.loads((out / "run.json").read_text())
    assert (
        run["evaluation"] == "ablations"
        and run["policies"] == list(VARIANTS)
        and run["ablations"]["policy"] == "lp0ap1"
    )
    for name, (row, switch) in VARIANTS.items():
        alg = run["algorithms"][name]
        assert (
            alg["logs"] == f"logs/{name}" and alg["variant"]["paper_row"] == row and alg["policy"]["ckpt"] == str(ckpt)
        )
        params = json.loads(
            episode_summary(out / alg["logs"] / "episodes" / "episode-000000.mcap")["metadata"]["policy_params"]
        )
        for key in ("recovery", "recenter", "shrink"):  # the policy that ran had exactly its one switch off
            assert params[key] is (switch[1] if switch and switch[0] == key else True), (name, key)

    md = (out / "table.md").read_text()
    assert "# Ablations (the paper's Table 3)" in md
    # random_checkpoint's file records no dataset: every row says its provenance is unknown
    for paper in (
        "| LP0AP1 | `lp0ap1` (provenance unknown) | none (full) | 2/2 |",
        "97.7 ± 1.4 |",
        "| No Recovery | `lp0ap1-no_recovery` (provenance unknown) | policy.recovery=false | 2/2 |",
        "96.0 ± 7.3 | ",
        "53.5 ± 30.3",
        "65.6 ± 27.2",
        "94.8 ± 6.6",
        "61.2 ± 28.9",
    ):
        assert paper in md, paper
    assert md.count("reference") >= 2 and md.count("(n=2)") == 6  # paired differences of 3 ablations x 2 columns
    table = rows(out / "table.csv")  # the same as data: each variant against the full policy
    assert [t["algorithm"] for t in table] == list(VARIANTS) and [t["paper_row"] for t in table] == [
        r for r, _ in VARIANTS.values()
    ]
    assert {t["reference"] for t in table} == {"lp0ap1"} and [t["pairs"] for t in table] == ["0", "2", "2", "2"]
    assert table[1]["paper_actions_mean"] == "53.5" and table[0]["d_actions_mean"] == ""


def test_an_ablation_run_resumes_and_report_rebuilds_it_with_videos(ablation):
    out, cmd, _ = ablation
    logs = sorted((out / "logs").rglob("*.mcap"))
    before = {p: p.stat().st_mtime_ns for p in logs}
    csv_before, md_before = (out / "results.csv").read_bytes(), (out / "table.md").read_bytes()
    data_before = {n: (out / n).read_bytes() for n in ("table.csv", "summary.json", "coverage_vs_time.svg")}
    r = evaluate(*cmd)
    assert r.returncode == 0 and "0 run now" in r.stdout, r.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in logs} == before
    (out / "results.csv").unlink()
    (out / "table.md").unlink()
    r = evaluate("report", out, "--video")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "results.csv").read_bytes() == csv_before and (out / "table.md").read_bytes() == md_before
    assert {n: (out / n).read_bytes() for n in data_before} == data_before
    assert sorted(p.relative_to(out).as_posix() for p in (out / "videos").rglob("*.mp4")) == sorted(
        f"videos/{v}/trial-{i}.mp4" for v in VARIANTS for i in range(2)
    )


def test_bad_ablations_are_refused_by_name_before_anything_is_written(tmp_path):
    out = tmp_path / "eval"
    r = evaluate("ablations", *SMALL, "--out", out)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: lp0ap1: a learned policy needs its checkpoint: add ckpt.lp0ap1=PATH (a training run's checkpoint)"
    ]
    r = evaluate("ablations", "--policy", "rand", *SMALL, "--out", out)
    assert r.returncode == 2 and "--policy=rand: has no 'recovery', 'recenter', 'shrink' parameter" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = evaluate("ablations", "--policy", "aep", "policy.recovery=false", *SMALL, "--out", out)
    assert r.returncode == 2 and "policy.recovery=false: ablations set policy.recovery themselves" in r.stderr
    r = evaluate("ablations", "--policy", "aep", "--trials", "0", "--out", out)
    assert r.returncode == 2 and "--trials=0" in r.stderr
    assert not out.exists()
    r = evaluate("ablations", "--help")
    assert r.returncode == 0 and "--policy aep needs no checkpoint" in " ".join(r.stdout.split())
