"""`python -m evaluate calibrate`: candidate cells measured on the baseline rows, on the real cell."""

from __future__ import annotations

import json

import cv2
import pytest

from collect.cell.config import SimCellConfig
from collect.recording.splits import start_rng
from evaluate.experiments.calibrate import (
    CRUMPLES_FILE,
    _cell_config,
    calibrate,
    crumple_stats,
    load_configs,
)
from evaluate.running.settings import UsageError


def test_every_candidate_is_a_valid_cell_and_slip_0475_is_the_default():
    configs = load_configs(None)
    assert {"sim_fast", "slip_0475", "mesh_2cm"} <= set(configs)
    for overrides in configs.values():
        cell, _ = _cell_config(overrides)
        SimCellConfig.from_dict(cell)  # a typo or an out-of-range value fails here, naming the field
    # The README's calibration table calls the default `slip_0475`: the same cell, field for field.
    assert _cell_config(configs["slip_0475"]) == _cell_config([])
    assert _cell_config(configs["mesh_2cm"]) == _cell_config(
        ["cell.garment.spacing=0.02", "cell.tool.grasp_strength=0.18"]
    )


def test_an_unknown_candidate_is_refused_by_name():
    with pytest.raises(UsageError, match="no_such_cell"):
        load_configs(["sim_fast", "no_such_cell"])


def test_calibrate_measures_the_baseline_rows_writes_the_report_and_resumes(tmp_path):
    out = tmp_path / "cal"
    first = calibrate(out, ["sim_fast"], crumples=2, trials=1, max_actions=1, seed=0, workers=1)
    fig = first["results"]["sim_fast"]
    assert fig["n"] == 2 and len(fig["coverage"]) == 2
    assert all(0.1 < c < 0.95 for c in fig["coverage"])  # crumpled, not flat and not gone
    assert 0 <= fig["clean_crumples"] <= 2
    for alg in ("rand", "aep", "oracle"):
        assert 0.0 < fig[f"{alg}_max"] <= 1.0 and fig[f"{alg}_wall_per_action"] > 0
    table = (out / "calibration.md").read_text()
    assert "`sim_fast`" in table and "| crumple_mean |" in table and "Most figures in band: `sim_fast`" in table
    saved = json.loads((out / "calibration.json").read_text())
    assert saved["sim_fast"]["coverage"] == fig["coverage"] and "images" not in saved["sim_fast"]
    montage = cv2.imread(str(out / "crumples.png"))
    assert montage is not None and montage.shape[1] == 2 * 160  # the two crumples, a quarter of 640 px each

    # A re-run keeps what is finished: the crumple statistics are read back, not crumpled again.
    crumples = out / "sim_fast" / "crumples.json"
    stamp = crumples.stat().st_mtime_ns
    again = calibrate(out, ["sim_fast"], crumples=2, trials=1, max_actions=1, seed=0, workers=1)
    assert crumples.stat().st_mtime_ns == stamp
    assert again["results"]["sim_fast"]["coverage"] == fig["coverage"]
    assert again["results"]["sim_fast"]["rand_max"] == fig["rand_max"]

    # Paired against that run: itself (resumed) differs by nothing, trial for trial; another cell's
    # crumples by exactly the mean of their per-crumple differences.
    same = calibrate(
        out, ["sim_fast"], crumples=2, trials=1, max_actions=1, seed=0, workers=1, against=out / "sim_fast"
    )
    diffs = same["results"]["sim_fast"]["paired"]
    assert diffs["RAND max coverage (points)"] == (0.0, 0.0, 1) and diffs["ORACLE actions"] == (0.0, 0.0, 1)
    assert "| AEP max coverage (points) | +0.0 ± 0.0 (n=1) |" in (out / "calibration.md").read_text()
    other = calibrate(
        tmp_path / "other",
        ["sim_fast"],
        crumples=2,
        trials=1,
        max_actions=1,
        seed=0,
        workers=1,
        grid=["primitives.crumple_drops=1"],
        crumples_only=True,
        against=out / "sim_fast",
    )
    (theirs,) = other["results"].values()
    mean, _, n = theirs["paired"]["crumple coverage (points)"]
    assert n == 2 and mean == pytest.approx(100 * (sum(theirs["coverage"]) - sum(fig["coverage"])) / 2) and mean != 0
    assert theirs["paired"]["RAND max coverage (points)"] == (None, None, 0)  # no flattening rows to pair


def test_a_reference_that_is_not_a_candidate_or_has_other_seeds_is_refused_before_anything_runs(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(UsageError, match=r"--against .*empty: no crumples.json or flatten/results.csv"):
        calibrate(tmp_path / "a", ["sim_fast"], crumples=2, trials=1, max_actions=1, seed=0, workers=1, against=empty)
    (tmp_path / "ref").mkdir()
    (tmp_path / "ref" / "crumples.json").write_text(json.dumps({"n": 2, "seed": 3, "coverage": [0.4, 0.4]}))
    with pytest.raises(UsageError, match=r"crumpled with seed 3; this run's --seed is 0"):
        calibrate(
            tmp_path / "a",
            ["sim_fast"],
            crumples=2,
            trials=1,
            max_actions=1,
            seed=0,
            workers=1,
            against=tmp_path / "ref",
        )
    assert not (tmp_path / "a").exists()


def test_a_grid_of_overrides_makes_one_candidate_per_point_and_crumples_only_skips_flattening(tmp_path):
    from collect.compose import make_cell

    out = tmp_path / "grid"
    r = calibrate(
        out,
        ["sim_fast"],
        crumples=2,
        trials=1,
        max_actions=1,
        seed=0,
        workers=1,
        grid=["primitives.crumple_drops=1,2"],
        crumples_only=True,
    )
    names = ["sim_fast+primitives.crumple_drops=1", "sim_fast+primitives.crumple_drops=2"]
    assert list(r["results"]) == names
    one, two = (r["results"][n] for n in names)
    assert one["coverage"] != two["coverage"] and "rand_max" not in one
    assert not (out / names[0] / "flatten").exists()
    # The grid point is that configuration: its first crumple, made again on a cell built from it.
    cell_cfg, prim = _cell_config(["cell=sim_fast", "primitives.crumple_drops=1"])
    cell = make_cell(cell_cfg)
    try:
        cell.reset("crumpled", start_rng("val", 0, 0), prim)  # calibration crumples are the val split's
        assert cell.observe().coverage == one["coverage"][0]
    finally:
        cell.close()
    table = (out / "calibration.md").read_text()
    assert all(f"`{n}`" in table for n in names) and "| rand_max | 48.0 %–62.0 % | 55.0 ± 6.0 | — | — |" in table
    assert " of 3 measured)." in table  # the crumple figures alone are scored


@pytest.mark.parametrize(
    "grid, message",
    [
        (["policy.lookahead=3"], r"policy.lookahead=3: expected a cell.\* or primitives.\* override"),
        (["cell.tool.grasp_strength=0.5,-1"], r"tool.grasp_strength=-1: expected >= 0.0"),
        (["cell.no_such_key=1"], r"cell.no_such_key"),
        (["cell.tool.grasp_strength=[1,2"], r"cell.tool.grasp_strength=\[1,2"),
    ],
)
def test_a_bad_grid_override_is_refused_by_name_before_anything_runs(tmp_path, grid, message):
    with pytest.raises(UsageError, match=message):
        calibrate(
            tmp_path / "bad",
            ["sim_fast"],
            crumples=2,
            trials=1,
            max_actions=1,
            seed=0,
            workers=1,
            grid=grid,
            crumples_only=True,
        )
    assert not (tmp_path / "bad").exists()


def test_the_cli_takes_a_grid_after_the_options_and_refuses_an_unknown_option(tmp_path):
    import subprocess
    import sys

    base = [
        sys.executable,
        "-m",
        "evaluate",
        "calibrate",
        "--configs",
        "sim_fast",
        "--crumples-only",
        "--out",
        str(tmp_path / "c"),
    ]
    r = subprocess.run([*base, "--bogus"], capture_output=True, text=True)
    assert r.returncode == 2 and "unrecognized '--bogus'" in r.stderr
    r = subprocess.run([*base, "policy.lookahead=3"], capture_output=True, text=True)
    assert r.returncode != 0 and "policy.lookahead=3: expected a cell.* or primitives.* override" in r.stderr
    assert not (tmp_path / "c").exists()


def test_a_candidate_name_too_long_for_its_directory_is_refused_before_anything_runs(tmp_path):
    long_value = "12.5" + "0" * 260  # a valid value, written out long enough to overflow a directory name
    with pytest.raises(
        UsageError, match=r"bytes, longer than its directory's name may be \(255\): name the fixed overrides"
    ):
        calibrate(
            tmp_path / "long",
            ["sim_fast"],
            crumples=1,
            trials=1,
            max_actions=1,
            seed=0,
            workers=1,
            grid=[f"primitives.recenter_noise_px={long_value}"],
            crumples_only=True,
        )
    assert not (tmp_path / "long").exists()


def test_crumples_of_another_configuration_are_never_resumed_as_this_one(tmp_path):
    one = _cell_config(["cell=sim_fast", "primitives.crumple_drops=1"])
    other = _cell_config(["cell=sim_fast", "primitives.crumple_drops=1", "cell.garment.mass=0.2"])
    first = crumple_stats(tmp_path, *one, n=1, seed=0, workers=1)
    assert crumple_stats(tmp_path, *one, n=1, seed=0, workers=1) == first  # resumed, not measured again
    written = (tmp_path / CRUMPLES_FILE).read_text()
    with pytest.raises(
        UsageError,
        match=r"crumples.json: crumples of another configuration \(cell.garment.mass: 0.1 on disk vs 0.2 now\)",
    ):
        crumple_stats(tmp_path, *other, n=1, seed=0, workers=1)
    assert (tmp_path / CRUMPLES_FILE).read_text() == written
    # A whole run checks every candidate's directory before it measures anything.
    out = tmp_path / "run"
    crumple_stats(out / "sim_fast", *other, n=1, seed=0, workers=1)  # as if sim_fast had been edited since
    with pytest.raises(UsageError, match=r"sim_fast/crumples.json: crumples of another configuration"):
        calibrate(out, ["sim_fast"], crumples=1, trials=1, max_actions=1, seed=0, workers=1)
    assert sorted(p.name for p in out.rglob("*")) == ["crumples.json", "sim_fast"]
