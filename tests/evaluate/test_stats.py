"""evaluate/reporting/stats.py against hand-worked values and brute force, and the tables' intervals, paired test
and split written from a tiny real evaluation (lp0ap1 and drop from an untrained pick FCN, 2 trials x 1 action)."""

import csv
import itertools
import json
import os
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from random_models import random_checkpoint

from evaluate.reporting import stats
from evaluate.reporting import summary as S

ROOT = Path(__file__).resolve().parents[2]


# ---- independent references ------------------------------------------------------------------


def brute_midranks(values) -> list[Fraction]:
    """Rank = values below + (ties, itself included, + 1) / 2."""
    return [sum(w < v for w in values) + Fraction(sum(w == v for w in values) + 1, 2) for v in values]


def brute_wilcoxon_p(differences) -> Fraction:
    """The two-sided p over every one of the 2^n sign assignments, in exact fractions."""
    d = [x for x in differences if x != 0]
    ranks = brute_midranks([abs(x) for x in d])
    total = sum(ranks)
    observed = sum(r for r, x in zip(ranks, d) if x > 0)
    hits = sum(
        abs(2 * sum(r for r, s in zip(ranks, signs) if s) - total) >= abs(2 * observed - total)
        for signs in itertools.product((0, 1), repeat=len(d))
    )
    return Fraction(hits, 2 ** len(d))


# ---- Wilcoxon signed-rank --------------------------------------------------------------------


def test_wilcoxon_with_every_difference_of_one_sign_is_the_two_extreme_assignments():
    for sign in (1, -1):
        t = stats.wilcoxon_signed_rank([sign * x for x in range(1, 11)])
        assert t.p == 2 / 1024 and t.method == "exact" and t.n == 10 and t.zeros == 0
        assert (t.w_plus, t.w_minus) == ((55.0, 0.0) if sign > 0 else (0.0, 55.0))


def test_wilcoxon_drops_zeros_and_gives_ties_midranks_as_worked_by_hand():
    # |d| = 1, 1, 2 -> midranks 1.5, 1.5, 3; W+ = 4.5 of 6, 1.5 from its mean 3. The 8 assignments' W+:
    # 0, 1.5, 1.5, 3, 3, 4.5, 4.5, 6 -> 6 of them at least 1.5 away: p = 6/8.
    t = stats.wilcoxon_signed_rank([1, -1, 2, 0, 0])
    assert (t.n, t.zeros, t.w_plus, t.w_minus, t.p, t.method) == (3, 2, 4.5, 1.5, 0.75, "exact")
    np.testing.assert_array_equal(stats.midranks([10, 20, 20, 5]), [2, 3.5, 3.5, 1])


def test_wilcoxon_exact_p_equals_enumerating_every_sign_assignment():
    rng = np.random.default_rng(7)
    cases = [[1, -2, 2, 0, 3, 3, -1, 4], [0.5, -0.5, 0.5, 2, -3, 3, 3, 0, 7]]
    cases += [list(rng.integers(-4, 5, size=12)) for _ in range(4)]  # many ties and zeros
    for d in cases:
        assert stats.wilcoxon_signed_rank(d).p == pytest.approx(float(brute_wilcoxon_p(d)), abs=1e-15), d


def test_wilcoxon_above_20_pairs_is_a_seeded_monte_carlo_close_to_the_exact_p():
    d = list(np.random.default_rng(3).normal(0.4, 1.0, size=24))
    mc = stats.wilcoxon_signed_rank(d)
    exact = stats.wilcoxon_signed_rank(d, exact_max_n=24)
    assert mc.method == "monte_carlo" and exact.method == "exact" and 0.01 < exact.p < 0.5
    se = np.sqrt(exact.p * (1 - exact.p) / stats.MONTE_CARLO_DRAWS)
    assert abs(mc.p - exact.p) < 4 * se
    assert stats.wilcoxon_signed_rank(d).p == mc.p  # the same draws every time
    # far beyond what 100,000 draws can resolve: never p = 0, the smallest estimate instead
    assert stats.wilcoxon_signed_rank(range(1, 31)).p == 1 / (stats.MONTE_CARLO_DRAWS + 1)


def test_wilcoxon_without_a_nonzero_difference_has_no_p():
    t = stats.wilcoxon_signed_rank([0, 0, 0])
    assert (t.n, t.zeros, t.p, t.method) == (0, 3, None, None)


# ---- sign test -------------------------------------------------------------------------------


def test_sign_test_is_the_exact_two_sided_binomial():
    assert stats.sign_test(9, 0) == stats.sign_test(0, 9) == 2 / 512
    assert stats.sign_test(8, 2) == 2 * (1 + 10 + 45) / 1024  # C(10, 0..2)
    assert stats.sign_test(5, 5) == 1.0 and stats.sign_test(1, 0) == 1.0  # capped at 1
    assert stats.sign_test(0, 0) is None


# ---- bootstrap -------------------------------------------------------------------------------


def test_bootstrap_counts_resample_every_trial_count_from_a_fixed_seed():
    c = stats.bootstrap_counts(10)
    assert c.shape == (10_000, 10) and (c.sum(axis=1) == 10).all()
    np.testing.assert_array_equal(c, stats.bootstrap_counts(10))  # bit for bit
    assert not np.array_equal(c, stats.bootstrap_counts(10, seed=1))
    assert abs(c.var() - 0.9) < 0.02  # multinomial(10, 1/10): variance 0.9 per cell
    assert (abs(c.sum(axis=0) - 10_000) < 500).all()  # every trial drawn as often (sd about 95 draws)


def test_bootstrap_interval_is_the_percentiles_of_the_resampled_means():
    values = np.array([61.0, 97.0, 88.0, 75.0, 93.0, 55.0, 97.5, 80.0, 90.0, 70.0])
    counts = stats.bootstrap_counts(len(values))
    low, high = stats.bootstrap_interval(values, counts)
    means = [
        np.repeat(values, k).mean() for k in counts
    ]  # brute force: each resample's trials, drawn as often as counted
    assert (low, high) == pytest.approx(tuple(np.percentile(means, [2.5, 97.5])), abs=1e-12)
    assert low < values.mean() < high
    assert stats.bootstrap_interval(values) == (low, high)  # the default counts are the fixed seed's
    # less spread, a narrower interval: the same resamples of values 10x closer to their mean
    squeezed = values.mean() + (values - values.mean()) / 10
    s_low, s_high = stats.bootstrap_interval(squeezed, counts)
    assert s_high - s_low == pytest.approx((high - low) / 10) and s_low < squeezed.mean() < s_high
    assert stats.bootstrap_interval([4.0] * 10, counts) == (4.0, 4.0)


def test_bootstrap_interval_of_a_row_with_missing_trials_uses_the_drawn_trials_it_has():
    values = [1.0, None, 3.0, 8.0, np.nan]
    counts = stats.bootstrap_counts(5)
    keep = np.array([0, 2, 3])
    present = [(k[keep] * np.array([1.0, 3.0, 8.0])).sum() / k[keep].sum() for k in counts if k[keep].sum()]
    assert stats.bootstrap_interval(values, counts) == pytest.approx(
        tuple(np.percentile(present, [2.5, 97.5])), abs=1e-12
    )
    assert stats.bootstrap_interval([None, None], stats.bootstrap_counts(2)) == (None, None)


def _run(policies: dict[str, bool], trials: int, reference: str | None = None) -> dict:
    """A run.json's shape: each algorithm's policy config with `ckpt` when learned."""
    return {
        "evaluation": "flatten",
        "policies": list(policies),
        "reference": reference,
        "protocol": {"trials": trials},
        "algorithms": {
            n: {"policy": {"_target_": n, **({"ckpt": f"{n}.ckpt"} if ckpt else {})}} for n, ckpt in policies.items()
        },
    }


def _rows(name: str, actions, coverage) -> list[dict]:
    return [
        {"algorithm": name, "trial": i, "actions": a, "actions_to_threshold": a, "max_coverage": c}
        for i, (a, c) in enumerate(zip(actions, coverage))
    ]


def test_paired_intervals_share_the_resamples_so_a_steady_difference_is_pinned_down():
    rng = np.random.default_rng(5)
    base = rng.uniform(0.4, 0.9, size=10)
    rows = _rows("rand", [100] * 10, base) + _rows("aep", [100] * 10, base + 0.05 + rng.normal(0, 0.002, 10))
    got = S.bootstrap_intervals(_run({"rand": False, "aep": False}, 10), rows)
    counts = stats.bootstrap_counts(10)
    diffs = np.array([r["max_coverage"] for r in rows[10:]]) - base
    assert got["aep"]["d_max_coverage"] == pytest.approx(
        tuple(np.percentile([np.repeat(diffs, k).mean() for k in counts], [2.5, 97.5])), abs=1e-12
    )
    d_width, row_width = np.diff(got["aep"]["d_max_coverage"])[0], np.diff(got["aep"]["max_coverage"])[0]
    assert d_width < 0.05 * row_width  # paired: the spread of the starts cancels
    assert got["rand"]["d_max_coverage"] == (None, None) and got["aep"]["d_actions"] == (0.0, 0.0)


# ---- the paired test's choice ------------------------------------------------------------------


def test_the_next_best_learned_row_has_the_fewest_actions_to_c_then_the_highest_coverage():
    run = _run({"rand": False, "oracle": False, "lp0ap1": True, "kp": True, "crl": True, "drop": True}, 4)
    rows = (
        _rows("rand", [2] * 4, [0.5] * 4)
        + _rows("oracle", [1] * 4, [1.0] * 4)  # fewer actions, but no checkpoint
        + _rows("lp0ap1", [10, 20, 30, 40], [0.97] * 4)
        + _rows("kp", [50] * 4, [0.9] * 4)
        + _rows("crl", [40, 40, 60, 60], [0.8] * 4)
        + _rows("drop", [50] * 4, [0.95] * 4)
    )
    assert S.next_best_learned(run, rows) == "drop"  # kp, crl and drop: 50 actions each; drop covers the most
    assert S.next_best_learned(run, [r for r in rows if r["algorithm"] != "drop"]) == "kp"
    assert S.next_best_learned(run, [r for r in rows if r["algorithm"] not in ("drop", "kp")]) == "crl"

    test = S.paired_test(run, rows)  # lp0ap1 - drop: -40, -30, -20, -10
    assert (test["against"], test["pairs"], test["fewer"], test["more"], test["equal"]) == ("drop", 4, 4, 0, 0)
    assert (
        test["wilcoxon"]["p"] == 2 / 16 and test["wilcoxon"]["method"] == "exact" and test["sign_test"]["p"] == 2 / 16
    )
    line = S.paired_test_lines(test)[3]
    assert line == (
        "`lp0ap1` vs `drop` on actions to C (the maximum when never reached), 4 paired trials: Wilcoxon signed-rank "
        "p = 0.125 (exact), sign test p = 0.125; `lp0ap1` fewer in 4, more in 0, equal in 0."
    )

    # no test without lp0ap1 or without another learned row
    assert S.paired_test(_run({"rand": False, "kp": True, "drop": True}, 4), rows) is None
    assert S.paired_test(_run({"rand": False, "lp0ap1": True, "oracle": False}, 4), rows) is None
    assert S.paired_test_lines(None) == []


def test_a_paired_test_with_one_nonzero_difference_is_not_defined():
    run = _run({"lp0ap1": True, "kp": True}, 3)
    test = S.paired_test(run, _rows("lp0ap1", [10, 20, 30], [0.97] * 3) + _rows("kp", [10, 20, 35], [0.9] * 3))
    assert (test["defined"], test["fewer"], test["equal"], test["wilcoxon"]["p"], test["sign_test"]["p"]) == (
        False,
        1,
        2,
        None,
        None,
    )
    assert (
        "Wilcoxon signed-rank and sign test not defined (fewer than 2 non-zero differences)"
        in S.paired_test_lines(test)[3]
    )


# ---- the tables, from a real evaluation ---------------------------------------------------------


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _per_trial(results: list[dict], name: str, key: str) -> np.ndarray:
    """results.csv's `key` of `name`, trial by trial."""
    mine = sorted((int(x["trial"]), float(x[key])) for x in results if x["algorithm"] == name)
    return np.array([v for _, v in mine])


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    base = tmp_path_factory.mktemp("stats")
    ckpt = random_checkpoint(base / "pick.ckpt")
    out = base / "eval"
    cmd = [
        sys.executable,
        "-m",
        "evaluate",
        "flatten",
        "--policies",
        "lp0ap1,drop",
        "--trials",
        "2",
        "--max-actions",
        "1",
        "primitives.crumple_drops=2",
        f"ckpt.lp0ap1={ckpt}",
        f"ckpt.drop={ckpt}",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    r = subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ, "MUJOCO_GL": "egl"}, check=False
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_tables_from_real_logs_carry_paired_intervals_the_paired_test_and_the_split(evaluation, tmp_path):
    from collect.recording.splits import stream_text
    from evaluate.reporting.report import write_outputs

    outputs = ("results.csv", "table.md", "table.csv", "summary.json")
    for split in (None, "val"):  # a run.json from before splits were recorded, and one with its split
        out = tmp_path / f"eval-{split}"
        shutil.copytree(evaluation, out)
        run = json.loads((out / "run.json").read_text())
        run["protocol"].pop("split", None)
        if split:
            run["protocol"]["split"] = split
        (out / "run.json").write_text(json.dumps(run))
        write_outputs(out)
        shown = split or "unrecorded"
        results, table, md = _csv(out / "results.csv"), _csv(out / "table.csv"), (out / "table.md").read_text()
        summary = json.loads((out / "summary.json").read_text())
        assert {x["split"] for x in results} == {shown} and [t["split"] for t in table] == [shown] * 2
        assert f"(trial i: {stream_text(shown, 0)})" in md and ("the val split" in md) == (split == "val")

        # every interval, recomputed from results.csv with the shared resamples
        counts = stats.bootstrap_counts(2)
        for t in table:
            name = t["algorithm"]
            for key in ("max_coverage", "actions", "actions_to_threshold"):
                want = np.percentile([np.repeat(_per_trial(results, name, key), k).mean() for k in counts], [2.5, 97.5])
                assert (float(t[f"{key}_ci_low"]), float(t[f"{key}_ci_high"])) == pytest.approx(tuple(want), abs=1e-12)
                assert float(t[f"{key}_ci_low"]) <= float(t[f"{key}_mean"]) <= float(t[f"{key}_ci_high"])
            if name == "lp0ap1":  # the reference (the first listed)
                assert t["d_max_coverage_ci_low"] == t["d_actions_ci_high"] == ""
                continue
            for key in ("max_coverage", "actions"):
                diffs = _per_trial(results, name, key) - _per_trial(results, "lp0ap1", key)
                want = np.percentile([np.repeat(diffs, k).mean() for k in counts], [2.5, 97.5])
                assert (float(t[f"d_{key}_ci_low"]), float(t[f"d_{key}_ci_high"])) == pytest.approx(
                    tuple(want), abs=1e-12
                )
            cov = (100 * float(t["max_coverage_ci_low"]), 100 * float(t["max_coverage_ci_high"]))
            assert f" [{cov[0]:.1f}, {cov[1]:.1f}] |" in md  # beside % Coverage (max)
            d_act = (float(t["d_actions_ci_low"]), float(t["d_actions_ci_high"]))
            assert f" [{d_act[0]:+.1f}, {d_act[1]:+.1f}] |" in md  # beside the paired Δ Actions
        assert [t["algorithm"] for t in summary["table"]] == ["lp0ap1", "drop"]
        assert summary["table"][1]["max_coverage_ci_low"] == float(table[1]["max_coverage_ci_low"])
        assert summary["bootstrap"]["resamples"] == 10_000

        # lp0ap1 against the other learned row, on the paired actions to C
        diffs = _per_trial(results, "lp0ap1", "actions_to_threshold") - _per_trial(
            results, "drop", "actions_to_threshold"
        )
        test = summary["paired_test"]
        assert (test["algorithm"], test["against"], test["pairs"]) == ("lp0ap1", "drop", 2)
        assert (test["fewer"], test["more"], test["equal"]) == (
            int((diffs < 0).sum()),
            int((diffs > 0).sum()),
            int((diffs == 0).sum()),
        )
        assert "## Paired test: `lp0ap1` vs the next-best learned row" in md
        if np.count_nonzero(diffs) < 2:
            assert test["wilcoxon"]["p"] is None and "sign test not defined (fewer than 2 non-zero differences)" in md
        else:
            assert test["wilcoxon"]["p"] == float(brute_wilcoxon_p(list(diffs)))

        before = {n: (out / n).read_bytes() for n in outputs}
        write_outputs(out)  # a rebuild: the same resamples, the same bytes
        assert {n: (out / n).read_bytes() for n in outputs} == before
