"""`python -m evaluate fold` and `drop-fit` through the CLI on the real sim, small."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from collect.policies.folding import FOLD_STEPS

ROOT = Path(__file__).resolve().parents[2]


def run(*args, check=True, timeout=600):
    r = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


def test_fold_evaluation_scores_paired_trials_against_the_goal_and_resumes(tmp_path):
    out = tmp_path / "fold"
    cmd = ["evaluate", "fold", "--policies", "fold_oracle,asm", "--trials", "2", "--workers", "2", "--out", str(out)]
    r = run(*cmd)
    printed = r.stdout
    assert (
        "| GOAL | GOAL |" in r.stdout and "0.74 ± 0.06" in r.stdout
    )  # the paper's HUMAN row beside the demonstrator's
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 4 and {r["algorithm"] for r in rows} == {"fold_oracle", "asm"}
    for r in rows:
        assert r["start"] == "flat_pose" and int(r["actions"]) == len(FOLD_STEPS) and r["ended"] == "goal"
        assert 0.5 < float(r["iou"]) <= 1.0 and 0.0 <= float(r["wrinkle"]) < 1.0
        assert float(r["start_coverage"]) > 0.97  # a flat start
    # trial i of both algorithms starts from the same pose: the same first image
    from collect.recording.log import read_episode

    first = [
        read_episode(out / "logs" / a / "episodes" / "episode-000001.mcap").steps[0].observation.rgb
        for a in ("fold_oracle", "asm")
    ]
    assert (first[0] == first[1]).all()
    assert (out / "goal.npz").is_file() and (out / "filmstrip-asm.png").is_file()
    for r in rows:  # per action: the sim clock and the policy's deciding time (trials.jsonl)
        assert float(r["sim_s_per_action"]) > 0 and 0 < float(r["policy_s_per_action"]) < float(r["wall_s_per_action"])
    table = list(csv.DictReader(open(out / "table.csv")))
    assert [t["algorithm"] for t in table] == ["GOAL", "fold_oracle", "asm"] and table[1]["paper_iou_mean"] == "0.74"
    summary = json.loads((out / "summary.json").read_text())
    assert (
        set(summary["performance"]) == {"fold_oracle", "asm"}
        and summary["files"]["filmstrips"]["asm"] == "filmstrip-asm.png"
    )
    assert "\n  asm: 2/2 trials, IoU " in printed and "\n  asm: policy " in printed
    before = (out / "results.csv").read_bytes()
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.mcap")}
    assert "0 run now" in run(*cmd).stdout
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.mcap")} == mtimes and (
        out / "results.csv"
    ).read_bytes() == before
    outputs = {
        p.name: p.read_bytes()
        for p in out.iterdir()
        if p.suffix in (".csv", ".md", ".json", ".png", ".parquet") and p.name != "run.json"
    }
    run("evaluate", "report", str(out))
    assert (out / "results.csv").read_bytes() == before
    assert {
        n: (out / n).read_bytes() for n in outputs
    } == outputs  # table.csv, summary.json, filmstrips: the same bytes


def test_flatten_and_fold_refuse_each_others_policies(tmp_path):
    r = run("evaluate", "fold", "--policies", "aep", "--out", str(tmp_path / "a"), check=False, timeout=120)
    assert r.returncode == 2 and "'aep' is a flattening policy" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("evaluate", "flatten", "--policies", "asm", "--out", str(tmp_path / "b"), check=False, timeout=120)
    assert r.returncode == 2 and "'asm' is a folding policy" in r.stderr


def test_drop_fit_from_logged_drops_and_pulls(tmp_path):
    run(
        "collect",
        "com_drop",
        "--n",
        "4",
        "--reset-every",
        "2",
        "--workers",
        "1",
        "primitives.crumple_drops=2",
        "--out",
        str(tmp_path / "drops"),
    )
    run(
        "collect",
        "aep",
        "--n",
        "4",
        "--reset-every",
        "4",
        "--workers",
        "1",
        "primitives.crumple_drops=2",
        "--no-stop-at-flat",
        "--out",
        str(tmp_path / "aep"),
    )
    r = run(
        "evaluate",
        "drop-fit",
        str(tmp_path / "drops"),
        str(tmp_path / "aep"),
        "--pnp-policy",
        "aep",
        "--out",
        str(tmp_path / "fit"),
    )
    fit = json.loads((tmp_path / "fit" / "drop_fit.json").read_text())
    assert fit["drops"] == 4 and fit["pnp_transitions"] >= 1 and 0.0 <= fit["threshold"] <= 1.0
    assert len(fit["policy"]) == 200 and fit["override"] in r.stdout and (tmp_path / "fit" / "drop_fit.png").is_file()
    r = run("evaluate", "drop-fit", str(tmp_path / "drops"), "--out", str(tmp_path / "fit2"), check=False)
    assert r.returncode == 1 and "needs pick-and-place and drop transitions" in r.stderr


def test_evaluate_fold_refuses_a_garment_family_without_folds():
    from evaluate.running.settings import UsageError, parse_settings

    with pytest.raises(
        UsageError, match=r"evaluate fold: cell.garment.family='towel' cannot be folded.*tshirt, longsleeve"
    ):
        parse_settings("fold_oracle", 1, 3, 0, None, ["garment=towel"], task="fold")
    settings = parse_settings("fold_oracle", 1, 3, 0, None, ["garment=longsleeve"], task="fold")
    assert settings.cell["garment"]["family"] == "longsleeve"
