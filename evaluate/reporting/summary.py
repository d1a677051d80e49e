"""An evaluation's machine-readable outputs and the lines printed at its end.

- `table.csv`: table.md as data, one row per algorithm: mean and standard deviation (population)
  over its trials of every figure of results.csv, the paired comparison with the reference
  algorithm, and the paper's values for its row (`FLATTEN_TABLE` / `FOLD_TABLE`). Coverage is a
  fraction of the flat shirt throughout (the paper's percentages divided by 100).
- `summary.json`: the same rows, the per-trial rows of results.csv, each algorithm's performance
  (policy time against the simulated action's time, per action), the trials whose logs do not
  read, the evaluation's config (run.json's protocol and every algorithm's composed config,
  overrides, checkpoints), the git commit of run.json and those of the trial logs, and the files
  written. Only run.json, the logs and the timing files go into it (no clock, no video), so a run
  and `report` of it write the same bytes.

The reference of the paired comparisons is `--reference NAME` (run.json's `reference`), else an
ablation evaluation's full policy, else the first algorithm listed. Beside each mean of a
flattening row (and each mean paired difference) is its paired bootstrap 95 % interval
(`bootstrap_intervals`, evaluate/reporting/stats.py), and `paired_test` compares LP0AP1 with the next-best
learned row trial by trial (Wilcoxon signed-rank and sign tests on actions to C).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from collect.recording.files import write_atomic
from evaluate.reporting import paper_numbers, stats
from evaluate.reporting.results import split_of, write_csv

TABLE_CSV = "table.csv"
SUMMARY_JSON = "summary.json"

PER_ACTION = ("sim_s_per_action", "wall_s_per_action", "policy_s_per_action")


OUTPUTS_NOTE = (
    "Per-trial rows: results.csv; this table as data: table.csv, summary.json; curves: coverage_vs_time.png (.svg); "
    "the median trial of each algorithm: filmstrip-<algorithm>.png."
)


def mean_sd(values, scale: float = 1.0, digits: int = 1) -> str:
    """'m ± s' (population sd) of the values that are not None, times `scale`; '—' when none."""
    v = [x for x in values if x is not None]
    if not v:
        return "—"
    a = np.asarray(v, dtype=np.float64) * scale
    return f"{a.mean():.{digits}f} ± {a.std():.{digits}f}"


def paper_pm(pair) -> str:
    """'m ± s' of one of the paper's (mean, sd) figures."""
    return f"{pair[0]:.1f} ± {pair[1]:.1f}"


def msd(values, scale: float = 1.0) -> tuple[float | None, float | None, int]:
    """Mean, population sd and count of the values that are not None (None, None, 0 if none)."""
    v = [float(x) for x in values if x is not None]
    if not v:
        return None, None, 0
    a = np.asarray(v, np.float64) * scale
    return float(a.mean()), float(a.std()), len(v)


def paired(
    rows: list[dict], name: str, reference: str, key: str, scale: float = 1.0
) -> tuple[float | None, float | None, int]:
    """Mean, sd and count of the per-trial differences `name - reference` of `key` over the trials both have."""
    a = {r["trial"]: r[key] for r in rows if r["algorithm"] == name}
    b = {r["trial"]: r[key] for r in rows if r["algorithm"] == reference}
    return msd([a[t] - b[t] for t in sorted(set(a) & set(b)) if a[t] is not None and b[t] is not None], scale)


CI_FIGURES = ("max_coverage", "actions", "actions_to_threshold")  # each row's means with an interval
PAIRED_CI_FIGURES = ("max_coverage", "actions")  # the paired differences with an interval (d_<figure>)


def _by_trial(rows: list[dict], name: str, key: str, n_trials: int) -> np.ndarray:
    """`key` of each trial index of `name` (NaN where the trial is missing or the value null)."""
    v = np.full(n_trials, np.nan)
    for r in rows:
        if r["algorithm"] == name and r[key] is not None:
            v[int(r["trial"])] = float(r[key])
    return v


def bootstrap_intervals(run: dict, rows: list[dict]) -> dict[str, dict[str, tuple[float | None, float | None]]]:
    """Per algorithm: the paired bootstrap 95 % interval of the mean of each CI_FIGURES figure, and
    of each mean paired difference d_<figure> (algorithm - reference; (None, None) for the reference).
    One set of resampled trial indices serves every row (trial i of each starts from the same state),
    so the intervals are paired and the same on every rebuild."""
    n_trials = max([int(run["protocol"]["trials"])] + [int(r["trial"]) + 1 for r in rows])
    counts = stats.bootstrap_counts(n_trials)
    ref = reference_of(run)
    out = {}
    for name in run["policies"]:
        got = {key: stats.bootstrap_interval(_by_trial(rows, name, key, n_trials), counts) for key in CI_FIGURES}
        for key in PAIRED_CI_FIGURES:
            if ref is None or name == ref:
                got[f"d_{key}"] = (None, None)
            else:  # NaN where either trial is missing: the difference is over the trials both have
                got[f"d_{key}"] = stats.bootstrap_interval(
                    _by_trial(rows, name, key, n_trials) - _by_trial(rows, ref, key, n_trials), counts
                )
        out[name] = got
    return out


def ci(interval, scale: float = 1.0, digits: int = 1, sign: bool = False) -> str:
    """' [low, high]' of a bootstrap interval ('' when there is none)."""
    low, high = interval
    if low is None:
        return ""
    f = f"{'+' if sign else ''}.{digits}f"
    return f" [{low * scale:{f}}, {high * scale:{f}}]"


# summary.json's record of how the intervals were drawn
BOOTSTRAP = {
    "method": "percentile; paired: one set of resampled trial indices for every row",
    "level": stats.CI_LEVEL,
    "resamples": stats.BOOTSTRAP_RESAMPLES,
    "seed": stats.BOOTSTRAP_SEED,
}

PAIRED_TEST_ALGORITHM = "lp0ap1"  # the paper's method, tested against the next-best learned row
PAIRED_TEST_FIGURE = "actions_to_threshold"
MIN_NONZERO_PAIRS = 2  # with one non-zero difference a two-sided test always gives p = 1: it tests nothing


def learned(run: dict, name: str) -> bool:
    """Whether the algorithm runs a trained checkpoint (its policy config has `ckpt`)."""
    return "ckpt" in run["algorithms"][name]["policy"]


def next_best_learned(run: dict, rows: list[dict], against: str = PAIRED_TEST_ALGORITHM) -> str | None:
    """The learned algorithm other than `against` with the fewest mean actions to C (the maximum when
    never reached), ties broken by the higher mean max coverage, then by run.json's order."""
    ranked = []
    for order, name in enumerate(run["policies"]):
        mine = [r for r in rows if r["algorithm"] == name]
        if name != against and learned(run, name) and mine:
            ranked.append(
                (msd(r[PAIRED_TEST_FIGURE] for r in mine)[0], -msd(r["max_coverage"] for r in mine)[0], order, name)
            )
    return min(ranked)[3] if ranked else None


def paired_test(run: dict, rows: list[dict]) -> dict | None:
    """LP0AP1 against the next-best learned row on the paired actions to C: the two-sided exact
    Wilcoxon signed-rank test (Monte Carlo above 20 non-zero pairs) and the exact sign test, over
    the trials both have. None unless the evaluation has `lp0ap1` and another learned row; the
    p-values are None ("not defined") with fewer than MIN_NONZERO_PAIRS non-zero differences."""
    a = PAIRED_TEST_ALGORITHM
    if a not in run["policies"] or not learned(run, a):
        return None
    b = next_best_learned(run, rows, a)
    if b is None:
        return None
    mine = {int(r["trial"]): r[PAIRED_TEST_FIGURE] for r in rows if r["algorithm"] == a}
    theirs = {int(r["trial"]): r[PAIRED_TEST_FIGURE] for r in rows if r["algorithm"] == b}
    trials = sorted(set(mine) & set(theirs))
    diffs = [mine[t] - theirs[t] for t in trials]
    fewer, more = sum(x < 0 for x in diffs), sum(x > 0 for x in diffs)
    defined = fewer + more >= MIN_NONZERO_PAIRS
    w = stats.wilcoxon_signed_rank(diffs)
    return {
        "algorithm": a,
        "against": b,
        "figure": PAIRED_TEST_FIGURE,
        "pairs": len(trials),
        "trials": trials,
        "fewer": fewer,
        "more": more,
        "equal": len(diffs) - fewer - more,
        "defined": defined,
        "wilcoxon": {
            "p": w.p if defined else None,
            "method": w.method if defined else None,
            "n": w.n,
            "zeros": w.zeros,
            "w_plus": w.w_plus,
            "w_minus": w.w_minus,
        },
        "sign_test": {"p": stats.sign_test(more, fewer) if defined else None},
    }


def _p(p: float) -> str:
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def paired_test_lines(test: dict | None) -> list[str]:
    """table.md's lines of paired_test() (none without a test)."""
    if test is None:
        return []
    a, b = f"`{test['algorithm']}`", f"`{test['against']}`"
    head = f"{a} vs {b} on actions to C (the maximum when never reached), {test['pairs']} paired trials: "
    if test["defined"]:
        w = test["wilcoxon"]
        how = "exact" if w["method"] == "exact" else f"Monte Carlo, {stats.MONTE_CARLO_DRAWS:,} draws"
        head += f"Wilcoxon signed-rank p = {_p(w['p'])} ({how}), sign test p = {_p(test['sign_test']['p'])}"
    else:
        head += f"Wilcoxon signed-rank and sign test not defined (fewer than {MIN_NONZERO_PAIRS} non-zero differences)"
    return [
        "",
        f"## Paired test: {a} vs the next-best learned row",
        "",
        f"{head}; {a} fewer in {test['fewer']}, more in {test['more']}, equal in {test['equal']}.",
        "",
        (
            f"{b} is the learned row (one with a checkpoint) with the fewest mean actions to C, "
            "then the highest mean max coverage. "
            "Both tests are two-sided on the per-trial differences, zero differences dropped; "
            "the Wilcoxon test ranks their sizes "
            f"(midranks for ties, exact over all sign assignments up to {stats.EXACT_MAX_N} non-zero pairs), "
            "the sign test counts "
            "their signs alone."
        ),
    ]


def pm(stat, digits: int = 1, sign: bool = False, pairs: bool = False) -> str:
    """'m ± s' of an msd()/paired() triple ('—' when empty); `pairs` adds '(n=...)'."""
    m, s, n = stat
    if m is None:
        return "—"
    return f"{m:{'+' if sign else ''}.{digits}f} ± {s:.{digits}f}" + (f" (n={n})" if pairs else "")


def reference_of(run: dict) -> str | None:
    """The algorithm the paired comparisons are against."""
    for ref in (run.get("reference"), (run.get("ablations") or {}).get("reference")):
        if ref in run.get("policies", []):
            return ref
    return run["policies"][0] if run.get("policies") else None


def _policy_of(run: dict, name: str) -> str:
    return (run["algorithms"][name].get("variant") or {}).get("of", name)


def _own_overrides(run: dict, name: str) -> str:
    alg = run["algorithms"][name]
    if alg.get("variant"):
        return " ".join(alg["variant"].get("overrides", []))
    return " ".join(o for o in alg.get("overrides", []) if o.lstrip("+~").startswith("policy."))


def _share(policy: float | None, sim: float | None) -> float | None:
    return None if policy is None or not sim else policy / sim


def _columns(*groups) -> list[tuple[str, str, str]]:
    out = []
    for g in groups:
        out += g
    return out


def _ms_cols(name: str, what: str, kind: str = "float64") -> list[tuple[str, str, str]]:
    return [(f"{name}_mean", kind, f"mean over the trials of {what}"), (f"{name}_sd", kind, f"population sd of {what}")]


def _ci_cols(name: str, what: str) -> list[tuple[str, str, str]]:
    how = "of the paired percentile bootstrap 95 % interval of the mean of"
    return [
        (f"{name}_ci_low", "float64", f"2.5th percentile {how} {what}"),
        (f"{name}_ci_high", "float64", f"97.5th percentile {how} {what}"),
    ]


_TIMES = (
    _ms_cols("sim_s_per_action", "the simulated cell's clock per action")
    + _ms_cols("wall_s_per_action", "this machine's wall clock per action (crumple included)")
    + _ms_cols("policy_s_per_action", "the policy's deciding time (policy.act) per action")
    + [
        (
            "policy_share_of_sim",
            "float64",
            "policy_s_per_action_mean / sim_s_per_action_mean: a decision's cost against the simulated action",
        )
    ]
)

FLATTEN_TABLE = _columns(
    [
        ("algorithm", "string", "the algorithm (policy or variant)"),
        ("policy", "string", "conf/policy/<policy>.yaml"),
        ("overrides", "string", "its own policy.* overrides"),
        ("paper_row", "string", "the paper's row shown beside it"),
        ("trials", "int64", "complete, readable trials"),
        ("trials_planned", "int64", "the evaluation's --trials"),
        ("unreadable", "int64", "trials whose complete-looking log does not read (left out)"),
        (
            "split",
            "string",
            "run.json's protocol.split: the start states' split (train, val, test; unrecorded before splits were)",
        ),
    ],
    _ms_cols("start_coverage", "start_coverage"),
    _ms_cols("max_coverage", "max_coverage (the paper's % Coverage, as a fraction)"),
    _ci_cols("max_coverage", "max_coverage"),
    _ms_cols("final_coverage", "final_coverage"),
    _ms_cols("actions", "actions (the paper's Actions)"),
    _ci_cols("actions", "actions"),
    [("reached", "int64", "trials that met the threshold C")],
    _ms_cols("actions_to_threshold", "actions_to_threshold (the maximum when never reached, as the paper)"),
    _ci_cols("actions_to_threshold", "actions_to_threshold"),
    _ms_cols("actions_to_threshold_reached", "actions_to_threshold over the trials that reached C"),
    _TIMES,
    [
        ("reference", "string", "the algorithm of the paired comparison"),
        ("pairs", "int64", "trials both have (0 for the reference)"),
    ],
    _ms_cols("d_max_coverage", "the per-trial differences (algorithm - reference) of max_coverage"),
    _ci_cols("d_max_coverage", "the per-trial differences of max_coverage"),
    _ms_cols("d_actions", "the per-trial differences (algorithm - reference) of actions"),
    _ci_cols("d_actions", "the per-trial differences of actions"),
    _ms_cols("paper_max_coverage", "the paper's % Coverage / 100"),
    _ms_cols("paper_actions", "the paper's Actions"),
    _ms_cols("paper_time_per_action", "the paper's Time/Act (s, the real robot)"),
    [("paper_dataset", "int64", "the paper's Dataset (null: N/A)")],
)
SWEEP_EXTRA = [
    ("job", "string", "the training sweep's job"),
    ("swept", "string", "its overrides that differ between the jobs"),
    ("train_best_val_loss", "float64", "its training's best_val_loss (metrics.json)"),
]

FOLD_TABLE = _columns(
    [
        ("algorithm", "string", "the algorithm (GOAL: the demonstration against itself after a random rigid move)"),
        ("policy", "string", "conf/policy/<policy>.yaml"),
        ("paper_row", "string", "the paper's Table 2 row"),
        ("trials", "int64", "complete, readable trials"),
        ("trials_planned", "int64", "the evaluation's --trials"),
        ("unreadable", "int64", "trials whose complete-looking log does not read (left out)"),
    ],
    _ms_cols("iou", "the fold IoU"),
    _ms_cols("wrinkle", "the wrinkle penalty"),
    _ms_cols("actions", "actions"),
    _TIMES,
    _ms_cols("paper_iou", "the paper's IoU"),
    _ms_cols("paper_wrinkle", "the paper's Wrinkle"),
    _ms_cols("paper_actions", "the paper's Actions"),
    _ms_cols("paper_time_per_action", "the paper's Time/Act (s, the real robot)"),
)


def _put(d: dict, name: str, stat) -> None:
    d[f"{name}_mean"], d[f"{name}_sd"] = stat[0], stat[1]


def _put_ci(d: dict, name: str, interval) -> None:
    d[f"{name}_ci_low"], d[f"{name}_ci_high"] = interval


def _put_pair(d: dict, name: str, pair, scale: float = 1.0) -> None:
    d[f"{name}_mean"], d[f"{name}_sd"] = (
        (None, None) if pair is None else (round(pair[0] / scale, 10), round(pair[1] / scale, 10))
    )


def _times(d: dict, mine: list[dict]) -> None:
    for key in PER_ACTION:
        _put(d, key, msd(r[key] for r in mine))
    d["policy_share_of_sim"] = _share(d["policy_s_per_action_mean"], d["sim_s_per_action_mean"])


def _paper_flatten(run: dict, name: str) -> tuple[str | None, paper_numbers.PaperRow | None]:
    row = (run["algorithms"][name].get("variant") or {}).get("paper_row")
    if row in paper_numbers.TABLE3:
        return row, paper_numbers.TABLE3[row]
    return paper_numbers.row_for(_policy_of(run, name))


def flatten_stats(run: dict, rows: list[dict], unreadable: list[dict]) -> list[dict]:
    """table.csv's rows of a flattening evaluation (flatten, ablations, sweep), in run.json's order."""
    trials = int(run["protocol"]["trials"])
    ref = reference_of(run)
    intervals = bootstrap_intervals(run, rows)
    out = []
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        row_name, p = _paper_flatten(run, name)
        d = {
            "algorithm": name,
            "policy": _policy_of(run, name),
            "overrides": _own_overrides(run, name),
            "paper_row": row_name,
            "trials": len(mine),
            "trials_planned": trials,
            "unreadable": sum(u["algorithm"] == name for u in unreadable),
            "split": split_of(run),
        }
        for key in ("start_coverage", "max_coverage", "final_coverage", "actions", "actions_to_threshold"):
            _put(d, key, msd(r[key] for r in mine))
        for key, interval in intervals[name].items():
            _put_ci(d, key, interval)
        d["reached"] = sum(bool(r["reached"]) for r in mine)
        _put(d, "actions_to_threshold_reached", msd(r["actions_to_threshold"] for r in mine if r["reached"]))
        _times(d, mine)
        d["reference"] = ref
        pair_cov = paired(rows, name, ref, "max_coverage") if ref is not None and name != ref else (None, None, 0)
        pair_act = paired(rows, name, ref, "actions") if ref is not None and name != ref else (None, None, 0)
        d["pairs"] = pair_cov[2]
        _put(d, "d_max_coverage", pair_cov)
        _put(d, "d_actions", pair_act)
        _put_pair(d, "paper_max_coverage", p.coverage if p else None, 100.0)
        _put_pair(d, "paper_actions", p.actions if p else None)
        _put_pair(d, "paper_time_per_action", p.time_per_action if p else None)
        d["paper_dataset"] = p.dataset if p else None
        if run["evaluation"] == "sweep":
            v = run["algorithms"][name].get("variant") or {}
            loss = (v.get("train_metrics") or {}).get("best_val_loss")
            d.update(
                job=v.get("job"),
                swept=" ".join(v.get("swept") or []),
                train_best_val_loss=None if loss is None else float(loss),
            )
        out.append(d)
    return out


def fold_stats(run: dict, rows: list[dict], unreadable: list[dict], goal: dict) -> list[dict]:
    """table.csv's rows of a folding evaluation: GOAL, then each algorithm."""
    trials = int(run["protocol"]["trials"])
    g = paper_numbers.TABLE2["GOAL"]
    empty = {c: None for c, _, _ in FOLD_TABLE}
    out = [
        {
            **empty,
            "algorithm": "GOAL",
            "paper_row": "GOAL",
            "trials": 0,
            "trials_planned": 0,
            "unreadable": 0,
            "iou_mean": float(goal["iou"]),
            "wrinkle_mean": float(goal["wrinkle"]),
            "paper_iou_mean": g.iou[0],
            "paper_iou_sd": g.iou[1],
            "paper_wrinkle_mean": g.wrinkle[0],
            "paper_wrinkle_sd": g.wrinkle[1],
        }
    ]
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        row_name = paper_numbers.FOLD_ROW.get(_policy_of(run, name))
        p = paper_numbers.TABLE2.get(row_name) if row_name else None
        d = {
            "algorithm": name,
            "policy": _policy_of(run, name),
            "paper_row": row_name,
            "trials": len(mine),
            "trials_planned": trials,
            "unreadable": sum(u["algorithm"] == name for u in unreadable),
        }
        for key in ("iou", "wrinkle", "actions"):
            _put(d, key, msd(r[key] for r in mine))
        _times(d, mine)
        for key in ("iou", "wrinkle", "actions", "time_per_action"):
            _put_pair(d, f"paper_{key}", getattr(p, key) if p else None)
        out.append(d)
    return out


def performance(stats: list[dict]) -> dict[str, dict]:
    """Per algorithm: the policy's time against the simulated action's, per action (mean over trials)."""
    keys = (
        "trials",
        "policy_s_per_action_mean",
        "sim_s_per_action_mean",
        "wall_s_per_action_mean",
        "policy_share_of_sim",
    )
    return {
        d["algorithm"]: {k.removesuffix("_mean"): d[k] for k in keys}
        for d in stats
        if d["algorithm"] != "GOAL" or d["trials"]
    }


# ---- what is printed -------------------------------------------------------------------------


def summary_lines(run: dict, stats: list[dict]) -> list[str]:
    """One line per algorithm."""
    lines = []
    for d in stats:
        name = d["algorithm"]
        if run["protocol"].get("task", run.get("evaluation", "flatten")) == "fold":
            if name == "GOAL":
                continue
            lines.append(
                f"{name}: {d['trials']}/{d['trials_planned']} trials, IoU {pm(_g(d, 'iou'), 2)}, "
                f"wrinkle {pm(_g(d, 'wrinkle'), 3)}, "
                f"{pm(_g(d, 'actions'))} actions"
            )
            continue
        line = (
            f"{name}: {d['trials']}/{d['trials_planned']} trials, max coverage {pm(_g(d, 'max_coverage', 100))} %, "
            f"{pm(_g(d, 'actions'))} actions, reached C {d['reached']}/{d['trials']}, "
            f"actions to C {pm(_g(d, 'actions_to_threshold'))} (the maximum when never reached)"
        )
        if d["pairs"]:
            line += (
                f"; vs {d['reference']} (paired, n={d['pairs']}): "
                f"Δ coverage {pm(_g(d, 'd_max_coverage', 100), sign=True)} points, "
                f"Δ actions {pm(_g(d, 'd_actions'), sign=True)}"
            )
        lines.append(line)
    return lines


def _g(d: dict, key: str, scale: float = 1.0):
    m, s = d.get(f"{key}_mean"), d.get(f"{key}_sd")
    return (None, None, 0) if m is None else (m * scale, (s or 0.0) * scale, 1)


def _s(v: float | None, digits: int) -> str:
    return "—" if v is None else f"{v:.{digits}f} s"


def performance_lines(stats: list[dict]) -> list[str]:
    """Per algorithm: policy time vs simulation time per action."""
    lines = []
    for name, p in performance(stats).items():
        share = "" if p["policy_share_of_sim"] is None else f" ({100 * p['policy_share_of_sim']:.1f} % of it)"
        lines.append(
            f"{name}: policy {_s(p['policy_s_per_action'], 4)} "
            f"vs simulated action {_s(p['sim_s_per_action'], 2)} per action"
            f"{share}; wall {_s(p['wall_s_per_action'], 2)} per action"
        )
    return lines


# ---- files -----------------------------------------------------------------------------------


def write_table_csv(out: Path, stats: list[dict], columns) -> None:
    write_csv(Path(out) / TABLE_CSV, [{c: d.get(c) for c, _, _ in columns} for d in stats], columns)


def write_summary(
    out: Path,
    run: dict,
    stats: list[dict],
    rows: list[dict],
    unreadable: list[dict],
    files: dict,
    log_commits: list[str],
    extra: dict | None = None,
) -> None:
    """summary.json (keys sorted, floats in full precision)."""

    keep = (
        "evaluation",
        "command",
        "commands",
        "git_commit",
        "git_dirty",
        "foldcell_version",
        "machine",
        "created",
        "ablations",
        "sweep",
    )
    summary = {
        **{k: run[k] for k in keep if k in run},
        "config": {k: run.get(k) for k in ("policies", "protocol", "algorithms", "overrides", "ckpt", "threshold")},
        "log_git_commits": sorted(set(log_commits)),
        "reference": reference_of(run)
        if run["protocol"].get("task", run.get("evaluation", "flatten")) != "fold"
        else None,
        "table": stats,
        "performance": performance(stats),
        "trials": rows,
        "unreadable": unreadable,
        "files": files,
        **(extra or {}),
    }
    write_atomic(Path(out) / SUMMARY_JSON, json.dumps(summary, indent=1, sort_keys=True, allow_nan=False) + "\n")


def unreadable_note(unreadable: list[dict]) -> str:
    """table.md's note of the trials left out (empty without any)."""
    if not unreadable:
        return ""
    items = "; ".join(f"`{u['log']}` ({u['algorithm']} trial {u['trial']})" for u in unreadable)
    return (
        f"\nUnreadable trial logs, left out of this table: {items}. "
        "Re-run the evaluation's command to run them again.\n"
    )
