"""`python -m evaluate generalise` on the real simulated cell, small: AEP on a seen shirt and an
unseen towel (2 start states, 2 actions each), resumed, reported, and its refusals."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from random_models import random_checkpoint

from evaluate.experiments.generalise import auc, generalise_settings, load_sets
from evaluate.running.settings import UsageError

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--starts", "2", "--max-actions", "2", "--workers", "2", "cell=sim_fast", "primitives.crumple_drops=1"]
SETS = """
seen:
  tshirt: []
unseen:
  towel_green: [garment=towel, cell.garment.color=green]
"""


def evaluate(*args, timeout=900):
    return subprocess.run(
        [sys.executable, "-m", "evaluate", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("generalise")
    sets = tmp / "sets.yaml"
    sets.write_text(SETS)
    out = tmp / "out"
    r = evaluate("generalise", "--policies", "aep", "--sets", sets, "--out", out, *SMALL)
    assert r.returncode == 0, r.stderr[-3000:]
    return sets, out, r


def test_one_row_per_trial_with_garment_family_and_set(run):
    _, out, _ = run
    got = rows(out / "results.csv")
    assert [(r["set"], r["garment"], r["family"], r["trial"]) for r in got] == [
        ("seen", "tshirt", "tshirt", "0"),
        ("seen", "tshirt", "tshirt", "1"),
        ("unseen", "towel_green", "towel", "0"),
        ("unseen", "towel_green", "towel", "1"),
    ]
    for r in got:
        peak, final, area, start = (
            float(r[k]) for k in ("peak_coverage", "final_coverage", "auc_coverage", "start_coverage")
        )
        assert peak >= final and peak >= start and 0.0 < area <= peak
        assert (out / r["log"]).is_file()
    # the towel's logs hold a towel: each garment is its own cell
    run_json = json.loads((out / "unseen" / "towel_green" / "run.json").read_text())
    assert run_json["protocol"]["cell"]["garment"]["family"] == "towel"
    assert run_json["protocol"]["cell"]["garment"]["color"] == "green"


def test_tables_and_plot(run):
    _, out, _ = run
    table = (out / "table.md").read_text()
    assert "| aep |" in table and "## By family" in table and "towel_green" in table
    metrics = {(r["set"], r["family"], r["metric"]) for r in rows(out / "table.csv")}
    assert ("seen", "", "auc_coverage") in metrics and ("unseen", "towel", "final_coverage") in metrics
    assert (out / "coverage_by_set.png").stat().st_size > 10_000


def test_rerun_resumes_nothing_and_report_rebuilds_the_same(run):
    sets, out, _ = run
    before = (out / "results.csv").read_bytes()
    r = evaluate("generalise", "--policies", "aep", "--sets", sets, "--out", out, *SMALL)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "(0 run now)" in r.stdout
    (out / "results.csv").unlink()
    r = evaluate("report", out)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "results.csv").read_bytes() == before


def test_other_settings_in_the_same_dir_are_refused(run):
    sets, out, _ = run
    r = evaluate(
        "generalise", "--policies", "aep", "--sets", sets, "--out", out, *SMALL[:-1], "primitives.crumple_drops=2"
    )
    assert r.returncode == 2 and "holds a generalisation run of other settings" in r.stderr


def test_auc_holds_the_last_coverage_to_the_budget():
    assert auc([0.2, 0.5, 0.9], 4) == pytest.approx((0.5 + 0.9 + 0.9 + 0.9) / 4)
    assert auc([0.3, 0.4, 0.6], 2) == pytest.approx(0.5)


def test_refusals(tmp_path):
    overlap = tmp_path / "overlap.yaml"
    overlap.write_text("seen:\n  a: []\nunseen:\n  b: [cell.garment.color=green]\n")
    with pytest.raises(UsageError, match=r"seen.a and unseen.b have the same shape"):
        generalise_settings("aep", "seen,unseen", 1, 1, 0, None, [], sets_file=overlap)
    look = tmp_path / "look.yaml"
    look.write_text("seen:\n  a: []\nunseen:\n  b: [garment=towel]\n")
    with pytest.raises(UsageError, match=r"the same look"):
        generalise_settings("aep", "seen,unseen", 1, 1, 0, None, [], sets_file=look)
    with pytest.raises(UsageError, match=r"--garments: 'nope' is not a set"):
        generalise_settings("aep", "nope", 1, 1, 0, None, [])
    with pytest.raises(UsageError, match=r"the garments come from the sets file"):
        generalise_settings("aep", "seen", 1, 1, 0, None, ["garment=towel"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("seen:\n  a: [cell.garment.family=skirt]\n")
    with pytest.raises(UsageError, match=r"seen.a: .*skirt"):
        generalise_settings("aep", "seen", 1, 1, 0, None, [], sets_file=bad)
    with pytest.raises(UsageError, match=r"no such file"):
        load_sets(tmp_path / "missing.yaml")


def test_default_sets_are_disjoint_and_build():
    identity, evaluations = generalise_settings("aep", "seen,unseen", 1, 1, 0, None, [])
    assert set(identity["sets"]) == {"seen", "unseen"}
    assert identity["families"]["seen.tshirt"] == "tshirt"
    assert len({identity["families"][k] for k in identity["families"] if k.startswith("unseen.")}) >= 4
    assert len(evaluations) == sum(len(g) for g in identity["sets"].values())


def _checkpoint_on(tmp_path: Path, name: str, overrides: list[str]) -> Path:
    """A pick FCN checkpoint (random weights) whose dataset is a real one, collected with `overrides`."""
    run, data = tmp_path / f"{name}-run", tmp_path / f"{name}-data"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    for cmd in (
        ["collect", "rand", "--n", "1", "--out", run, "cell=sim_fast", "primitives.crumple_drops=1", *overrides],
        ["datasets", "build", run, "--out", data],
    ):
        r = subprocess.run([sys.executable, "-m", *map(str, cmd)], cwd=ROOT, capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr[-2000:]
    dataset = {"path": str(data), "manifest_sha256": None, "splits": ["train"]}
    return random_checkpoint(tmp_path / f"{name}.ckpt", dataset=dataset)


def test_a_model_trained_on_an_unseen_garment_is_refused(tmp_path):
    towel = _checkpoint_on(tmp_path, "towel", ["garment=towel", "cell.garment.color=green"])
    unseen = r"its dataset holds a garment with the (shape|look) of unseen\.(towel_green|tshirt_small_green)"
    with pytest.raises(UsageError, match=unseen):
        generalise_settings("lp0ap1", "seen,unseen", 1, 1, 0, None, [f"ckpt.lp0ap1={towel}", "cell=sim_fast"])
    shirt = _checkpoint_on(tmp_path, "shirt", [])
    identity, _ = generalise_settings("lp0ap1", "seen,unseen", 1, 1, 0, None, [f"ckpt.lp0ap1={shirt}", "cell=sim_fast"])
    assert identity["trained_on"]["lp0ap1"].startswith("1 garment(s), none with the shape or look")


def test_a_policy_added_later_runs_only_its_own_trials(run):
    """Last in this file: it adds ORACLE to the module's run."""
    sets, out, _ = run
    before = [r for r in rows(out / "results.csv")]
    r = evaluate("generalise", "--policies", "oracle", "--sets", sets, "--out", out, *SMALL)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "(4 run now)" in r.stdout
    after = rows(out / "results.csv")
    assert [x for x in after if x["policy"] == "aep"] == before
    assert sorted((x["set"], x["trial"]) for x in after if x["policy"] == "oracle") == sorted(
        (x["set"], x["trial"]) for x in before
    )
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["policies"] == ["aep", "oracle"] and len(run_json["commands"]) == 2


@pytest.mark.slow  # two submitit jobs per garment: a minute or more on 2 cores
def test_shards_give_the_single_machine_results(run, tmp_path):
    sets, out, _ = run
    sharded = tmp_path / "sharded"
    r = evaluate(
        "generalise",
        "--policies",
        "aep",
        "--sets",
        sets,
        "--out",
        sharded,
        *SMALL,
        "--shards",
        "2",
        "hydra/launcher=submitit_local",
    )
    assert r.returncode == 0, r.stderr[-2000:]
    keep = ("policy", "set", "garment", "trial", "start_coverage", "peak_coverage", "final_coverage", "auc_coverage")
    mine = [{k: x[k] for k in keep} for x in rows(sharded / "results.csv")]
    assert mine == [{k: x[k] for k in keep} for x in rows(out / "results.csv") if x["policy"] == "aep"]
