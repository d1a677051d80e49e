"""`python -m evaluate sweep MULTIRUN_DIR` on the real simulated cell: every checkpoint of a training
sweep, 1 trial x 2 actions each. Fast: a sweep directory laid out as `python -m train -m` writes it,
with pick FCN checkpoints in the training format (random weights). Slow: a real 2-job sweep."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from random_models import random_checkpoint

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--trials", "1", "--max-actions", "2", "primitives.crumple_drops=2"]


def run(*args, timeout=900):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env
    )


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_job(job: Path, overrides: list[str], seed: int, model: str = "pick_fcn") -> None:
    """One job directory of a training sweep: checkpoints/best.ckpt (conf/model/<model>.yaml's net
    at ResNet-18 with random weights, as train.bench_crl writes one), .hydra/overrides.yaml, metrics.json."""
    random_checkpoint(job / "checkpoints" / "best.ckpt", model, seed)
    (job / ".hydra").mkdir()
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    (job / "metrics.json").write_text(json.dumps({"model": model, "best_val_loss": 0.1 * (seed + 1)}))


def test_a_sweep_evaluates_every_checkpoint_with_paired_trials_one_row_per_job(tmp_path):
    sweep = tmp_path / "multirun"
    for job, lr in (("0", "0.001"), ("1", "0.0001")):
        write_job(sweep / job, ["data.path=data/x", f"optimizer.lr={lr}", "trainer.max_epochs=1"], int(job))
    (sweep / "2" / ".hydra").mkdir(parents=True)  # a job that saved no checkpoint (failed)
    (sweep / "2" / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["optimizer.lr=1.0"]))
    out = tmp_path / "eval"
    cmd = ["evaluate", "sweep", sweep, "--policy", "lp0ap1", *SMALL, "--workers", "2", "--out", out]
    r = run(*cmd)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"note: {sweep}/2: no checkpoints/best.ckpt" in r.stderr
    got = rows(out / "results.csv")
    assert [x["algorithm"] for x in got] == ["lp0ap1-0", "lp0ap1-1"]
    assert got[0]["start_coverage_px"] == got[1]["start_coverage_px"]  # paired: the same seeded crumple
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["evaluation"] == "sweep" and run_json["sweep"]["dir"] == str(sweep.resolve())
    for job in ("0", "1"):
        alg = run_json["algorithms"][f"lp0ap1-{job}"]
        assert (
            alg["policy"]["ckpt"] == str((sweep / job / "checkpoints" / "best.ckpt").resolve())
            and alg["logs"] == f"logs/lp0ap1-{job}"
        )
    md = (out / "table.md").read_text()
    # one row per job showing what the sweep varied (not what all jobs share), its training loss
    # (these hand-made checkpoints record no dataset, so each row says its provenance is unknown)
    assert "| 0 (`lp0ap1-0`) (provenance unknown) | optimizer.lr=0.001 | 0.1 | 1/1 |" in md
    assert "| 1 (`lp0ap1-1`) (provenance unknown) | optimizer.lr=0.0001 | 0.2 | 1/1 |" in md
    assert "data.path" not in md and "Best: job " in md and "97.7 ± 1.4" in md  # the paper's LP0AP1 for reference
    assert "0 run now" in run(*cmd).stdout  # resumes


def test_a_sweep_with_a_checkpoint_of_another_model_is_refused_by_name(tmp_path):
    sweep = tmp_path / "multirun"
    write_job(sweep / "0", ["optimizer.lr=0.001"], 0, model="crl")
    out = tmp_path / "eval"
    r = run("evaluate", "sweep", sweep, "--policy", "lp0ap1", *SMALL, "--out", out)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("error: lp0ap1-0: ") and "'crl' checkpoint" in r.stderr and not out.exists()
    r = run("evaluate", "sweep", tmp_path / "nope", "--policy", "lp0ap1", "--out", out)
    assert r.returncode == 2 and "nope: no such directory" in r.stderr


@pytest.mark.slow
def test_a_real_training_sweep_of_two_jobs_is_evaluated(tmp_path):
    """collect RAND -> dataset -> oracle labels -> python -m train -m (2 jobs x 1 epoch) -> evaluate sweep."""
    r = run(
        "collect",
        "rand",
        "--n",
        "8",
        "--reset-every",
        "4",
        "--seed",
        "2",
        "--workers",
        "1",
        "primitives.crumple_drops=2",
        "--out",
        tmp_path / "run",
    )
    assert r.returncode == 0, r.stderr[-2000:]
    from datasets.build import build
    from datasets.labels import label_with_oracle

    build([tmp_path / "run"], tmp_path / "ds", ["test"])
    label_with_oracle(tmp_path / "ds")
    sweep = tmp_path / "multirun"
    r = run(
        "train",
        "--multirun",
        "model.net.backbone=resnet18",
        "data.resolution=64",
        "data.num_workers=0",
        "trainer.max_epochs=1",
        f"data.path={tmp_path / 'ds'}",
        "data.val_fraction=0.3",
        "optimizer.lr=1e-3,1e-4",
        f"hydra.sweep.dir={sweep}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "eval"
    r = run("evaluate", "sweep", sweep, "--policy", "lp0ap1", *SMALL, "--workers", "2", "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert [x["algorithm"] for x in rows(out / "results.csv")] == ["lp0ap1-0", "lp0ap1-1"]
    md = (out / "table.md").read_text()
    assert (
        "| 0 (`lp0ap1-0`) | optimizer.lr=0.001 |" in md
        and "| 1 (`lp0ap1-1`) | optimizer.lr=0.0001 |" in md
        and "Best: job " in md
    )
