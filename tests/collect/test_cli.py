import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "collect", *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )


def test_help_lists_the_commands():
    r = run("--help")
    assert r.returncode == 0 and "demo" in r.stdout and "bench" in r.stdout


def test_demo_writes_before_after_image(tmp_path):
    r = run("demo", "--out", str(tmp_path), "--max-actions", "3", "primitives.crumple_drops=2")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["actions"] == 3 and len(summary["coverage"]) == 4
    import cv2

    img = cv2.imread(str(tmp_path / "before_after.png"))
    assert img.shape == (360, 1280, 3)


def test_bad_override_is_a_clear_error():
    r = run("demo", "cell.garment.mass=-2")
    assert r.returncode != 0 and "garment.mass=-2: expected > 0.0" in r.stderr
    r = run("demo", "notanoverride")
    assert r.returncode == 2 and "expected key=value" in r.stderr


def test_bench_times_two_cells_side_by_side():
    r = run("bench", "--crumples", "1", "--against", "sim_fast", "--json", "primitives.crumple_drops=2")
    assert r.returncode == 0, r.stderr
    figures = json.loads(r.stdout.strip().splitlines()[-1])
    mine, other = figures, figures["against"]
    assert mine["cell"]["shell"] != other["cell"]["shell"]  # the calibrated cell against the fast one
    assert mine["samples"]["pick_and_place"] == other["samples"]["pick_and_place"] == 10
    assert "ratios, this cell / cell=sim_fast:" in r.stdout
    r = run("bench", "--crumples", "1", "--against", "nosuchcell")
    assert r.returncode == 2 and "nosuchcell" in r.stderr


@pytest.mark.slow  # three benches of the cell: over a minute on 2 cores
def test_bench_times_families_beside_the_shirt_in_one_run():
    r = run("bench", "--crumples", "1", "--families", "towel", "--json", "cell=sim_fast", "primitives.crumple_drops=1")
    assert r.returncode == 0, r.stderr
    fam = json.loads(r.stdout.strip().splitlines()[-1])["families"]
    assert [f["family"] for f in fam["families"]] == ["towel"] and len(fam["shirt"]["runs"]) == 2
    towel = fam["families"][0]
    assert towel["pick_and_place_ratio"] == towel["pick_and_place_s"] / fam["shirt"]["pick_and_place_s"]
    assert towel["vertices"] != fam["shirt"]["vertices"]  # a towel's mesh, not the shirt's
    r = run("bench", "--families", "skirt")
    assert r.returncode == 2 and "'skirt' is not a family" in r.stderr
