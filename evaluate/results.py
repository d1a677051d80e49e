"""Results of a flattening evaluation, from its directory's logs alone: rows, table, curves.

One row per complete trial log (`DIR/logs/<algorithm>/episodes/episode-<trial>.mcap`), read
with `collect.log.episode_summary` (no image is decoded, except the first one of a trial that
executed no action). The stop rule of `DIR/run.json` is applied to the logged coverage of every
observation, so `reached` and `actions_to_threshold` are what the live run decided.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from collect.collector import EPISODES_DIR, episode_name
from collect.log import LogError, decode_png, episode_summary, read_rgb_png
from collect.perception import GarmentPerception
from evaluate import paper
from evaluate.protocol import StopRule
from evaluate.settings import EVALUATIONS, EvaluationError, UsageError
from evaluate.trials import read_timings

RUN_FILE = "run.json"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"
TABLE_MD = "table.md"
PLOT_PNG = "coverage.png"

# (column, pyarrow type name, what it is) — docs/evaluate.md lists the same.
COLUMNS = [
    ("algorithm", "string", "the policy (conf/policy/<name>.yaml)"),
    ("trial", "int64", "trial index i; the episode is seeded default_rng([seed, i])"),
    ("seed", "int64", "the evaluation's --seed"),
    ("start_coverage", "float64", "coverage of o_0 (after the crumple), fraction of the flat shirt"),
    ("max_coverage", "float64", "the highest coverage of o_0..o_T"),
    ("final_coverage", "float64", "coverage of o_T"),
    ("start_coverage_px", "int64", "o_0's mask pixels"),
    ("max_coverage_px", "int64", "the most mask pixels of o_0..o_T"),
    ("final_coverage_px", "int64", "o_T's mask pixels"),
    ("actions", "int64", "actions executed (T)"),
    ("reached", "bool", "whether an observation met the threshold"),
    ("actions_to_threshold", "int64", "actions before the first observation at the threshold (null: never)"),
    ("ended", "string", "why the episode ended: goal, max_actions, unstable: ..."),
    ("threshold", "string", "the stop rule: coverage>=0.96 or coverage_px>=45000"),
    ("sim_seconds", "float64", "the cell's clock summed over the actions (not the crumple)"),
    ("wall_seconds", "float64", "wall-clock seconds of the trial (crumple included; null if not recorded)"),
    ("log", "string", "the trial's episode log, relative to DIR"),
]


def load_run(out: Path) -> dict:
    path = Path(out) / RUN_FILE
    if not path.is_file():
        raise UsageError(f"{out}: no {RUN_FILE} of an evaluation here (expected the --out of python -m evaluate flatten)")
    try:
        run = json.loads(path.read_text())
    except ValueError as err:
        raise UsageError(f"{path}: unreadable ({err})") from None
    if run.get("evaluation") not in EVALUATIONS or "protocol" not in run:
        raise UsageError(f"{path}: not the run.json of an evaluation ({', '.join(EVALUATIONS)})")
    return run


def _first_coverage(path: Path, perception: dict) -> tuple[float, int]:
    """Coverage of o_0 from its logged image (for a trial that executed no action)."""
    rgb = decode_png(read_rgb_png(path, 0), f"{path} observation 0")
    p = GarmentPerception.from_dict(perception)
    px = int(np.count_nonzero(p.mask(rgb)))
    return px / p.flat_px, px


def trial_row(out: Path, algorithm: str, path: Path, rule: StopRule, timings: dict[int, dict]) -> tuple[dict, list[float]]:
    """One trial's row and its coverage curve o_0..o_T."""
    try:
        info = episode_summary(path)
    except (LogError, OSError, ValueError) as err:
        raise EvaluationError(f"{path}: a complete-looking trial log that does not read ({err}); move it away and re-run") from err
    meta, steps = info["metadata"], info["steps"]
    if steps:
        cov = [float(steps[0]["coverage_before"])] + [float(s["coverage_after"]) for s in steps]
        px = [int(steps[0]["coverage_before_px"])] + [int(s["coverage_after_px"]) for s in steps]
    else:
        c0, p0 = _first_coverage(path, json.loads(meta["perception"]))
        cov, px = [c0], [p0]
    hits = [k for k in range(len(cov)) if rule.reached(cov[k], px[k])]
    trial = int(meta["episode_index"])
    wall = timings.get(trial, {}).get("wall_seconds")
    row = {
        "algorithm": algorithm,
        "trial": trial,
        "seed": int(meta["seed"]),
        "start_coverage": cov[0],
        "max_coverage": max(cov),
        "final_coverage": cov[-1],
        "start_coverage_px": px[0],
        "max_coverage_px": max(px),
        "final_coverage_px": px[-1],
        "actions": len(steps),
        "reached": bool(hits),
        "actions_to_threshold": hits[0] if hits else None,
        "ended": info["summary"].get("ended", ""),
        "threshold": rule.label,
        "sim_seconds": float(sum(float(s["sim_seconds"]) for s in steps)),
        "wall_seconds": None if wall is None else float(wall),
        "log": path.relative_to(out).as_posix(),
    }
    return row, cov


def collect_rows(out: Path, run: dict) -> tuple[list[dict], dict[str, list[list[float]]]]:
    """Rows of every complete trial (algorithm order of run.json, trial order), and the curves."""
    out = Path(out)
    rule = StopRule.from_dict(run["protocol"]["threshold"])
    trials = int(run["protocol"]["trials"])
    rows, curves = [], {}
    for name in run["policies"]:
        run_dir = out / run["algorithms"][name]["logs"]
        timings = read_timings(run_dir)
        curves[name] = []
        for i in range(trials):
            path = run_dir / EPISODES_DIR / episode_name(i)
            if path.is_file():
                row, curve = trial_row(out, name, path, rule, timings)
                rows.append(row)
                curves[name].append(curve)
    return rows, curves


# ---- files -----------------------------------------------------------------------------------


def _replace(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(path: Path, rows: list[dict], columns=COLUMNS) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c for c, _, _ in columns])
    for r in rows:
        w.writerow([_cell(r[c]) for c, _, _ in columns])
    _replace(path, buf.getvalue().encode())


def write_parquet(path: Path, rows: list[dict], columns=COLUMNS) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([(c, types[t]) for c, t, _ in columns])
    table = pa.Table.from_pylist(rows, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---- the table -----------------------------------------------------------------------------


def _ms(values, scale: float = 1.0, digits: int = 1) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "—"
    a = np.asarray(v, dtype=np.float64) * scale
    return f"{a.mean():.{digits}f} ± {a.std():.{digits}f}"


def _pm(pair) -> str:
    return f"{pair[0]:.1f} ± {pair[1]:.1f}"


def format_table(run: dict, rows: list[dict]) -> str:
    """table.md: the paper's Table 1 columns for flattening, ours beside the paper's."""
    proto = run["protocol"]
    rule = StopRule.from_dict(proto["threshold"])
    trials = int(proto["trials"])
    learned = {n for n, a in run["algorithms"].items() if "ckpt" in a["policy"]}
    L = [
        "# Flattening (the paper's Table 1)",
        "",
        f"Ours: MuJoCo simulated cell, {trials} trials per algorithm from the same seeded crumples (trial i: "
        f"default_rng([{proto['seed']}, i])), at most {proto['max_actions']} actions, stopping at {rule.describe()}. "
        "Paper: the real Google Reach cell, 10 trials, at most 100 actions, C = 45,000 px (96 % of its 47,000 px flat shirt).",
        "",
        "| Algorithm | Paper row | Trials | Start coverage % | paper | % Coverage (max) | paper | Actions | paper "
        "| Reached C | Actions to C (reached) | Time/Act (s, sim) | paper (s, real) | Wall/Act (s) | Dataset (paper) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    notes = []
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        row_name, p = paper.row_for(name)
        shown = row_name or "—"
        if name in paper.NOTES:
            notes.append(f"- `{name}` → {row_name}: {paper.NOTES[name]}.")
            shown += "*"
        acted = [r for r in mine if r["actions"] > 0]
        walls = [r for r in acted if r["wall_seconds"] is not None]
        own_dataset = "—" if name in learned else "N/A"
        dataset = own_dataset if p is None else (str(p.dataset) if p.dataset is not None else "N/A")
        scoped = [o for o in run["algorithms"][name].get("overrides", []) if o.lstrip("+~").startswith("policy.")]
        L.append(
            "| "
            + " | ".join(
                [
                    f"`{name}`" + (f" ({' '.join(scoped)})" if scoped else ""),
                    shown,
                    f"{len(mine)}/{trials}",
                    _ms([r["start_coverage"] for r in mine], 100),
                    _pm(paper.START_COVERAGE) + "†" if p else "—",
                    _ms([r["max_coverage"] for r in mine], 100),
                    _pm(p.coverage) if p else "—",
                    _ms([r["actions"] for r in mine]),
                    _pm(p.actions) if p else "—",
                    f"{sum(r['reached'] for r in mine)}/{len(mine)}" if mine else "—",
                    _ms([r["actions_to_threshold"] for r in mine if r["reached"]]),
                    _ms([r["sim_seconds"] / r["actions"] for r in acted]),
                    _pm(p.time_per_action) if p else "—",
                    _ms([r["wall_seconds"] / r["actions"] for r in walls], digits=2),
                    dataset,
                ]
            )
            + " |"
        )
    L += [
        "",
        "Mean ± standard deviation (population) over the trials. % Coverage is the maximum coverage of a trial as a "
        "percentage of the flat shirt's mask; Actions counts the actions executed (the maximum when C was never "
        "reached, as the paper counts them); Reached C counts trials that met the threshold; Time/Act is the simulated "
        "cell's clock per action (the paper's is the real robot's); Wall/Act is this machine's wall clock per action "
        "(crumple included). Dataset is the paper's training-set size (ours is not recorded in a checkpoint).",
        f"† the paper's start coverage is one figure for its protocol: {paper.START_COVERAGE[0]} % ± "
        f"{paper.START_COVERAGE[1]} % over {paper.START_COVERAGE_TRIALS} crumples of 6 actions "
        f"(ours: primitives.crumple_drops={proto['primitives'].get('crumple_drops')}).",
    ]
    if notes:
        L += ["", "\\* where ours is not the paper's algorithm:", *notes]
    first = run["algorithms"][run["policies"][0]] if run["policies"] else {}
    common = [o for o in first.get("overrides", []) if not o.lstrip("+~").startswith("policy.")]
    L += ["", f"Overrides (cell, primitives): {' '.join(common) if common else 'none'}. Per-trial rows: results.csv; curves: coverage.png."]
    return "\n".join(L) + "\n"


def write_outputs(out: Path, video: bool = False) -> dict:
    """results.csv, results.parquet, table.md and coverage.png of DIR (a folding evaluation's:
    evaluate.fold's outputs), from its logs; with `video`, each trial's MP4 (evaluate.video).
    table.md: Table 1's layout, an ablation evaluation's Table 3's, a sweep's one row per job."""
    from evaluate.plot import plot_coverage

    out = Path(out)
    run = load_run(out)
    if run["evaluation"] == "fold":
        from evaluate.fold import write_fold_outputs

        figures = write_fold_outputs(out)
        if video:
            figures["videos"] = _videos(out, run)
        return figures
    rows, curves = collect_rows(out, run)
    write_csv(out / RESULTS_CSV, rows)
    write_parquet(out / RESULTS_PARQUET, rows)
    if run["evaluation"] == "ablations":
        from evaluate.ablations import format_ablation_table

        table = format_ablation_table(run, rows)
    elif run["evaluation"] == "sweep":
        from evaluate.sweep import format_sweep_table

        table = format_sweep_table(run, rows)
    else:
        table = format_table(run, rows)
    _replace(out / TABLE_MD, table.encode())
    rule = StopRule.from_dict(run["protocol"]["threshold"])
    flat_px = _flat_px(out, run)
    level = rule.value if rule.rule == "fraction" else (rule.value / flat_px if flat_px else None)
    plot = plot_coverage(out / PLOT_PNG, curves, level, int(run["protocol"]["max_actions"]))
    figures = {"rows": len(rows), "table": table, "plot": plot}
    if video:
        figures["videos"] = _videos(out, run)
    return figures


def _videos(out: Path, run: dict) -> str:
    from evaluate.video import write_videos

    return write_videos(out, run)


def _flat_px(out: Path, run: dict) -> float | None:
    """The cell's flat-shirt pixels, from the first trial log's perception (for the px rule's line)."""
    for name in run["policies"]:
        for f in sorted((out / run["algorithms"][name]["logs"] / EPISODES_DIR).glob("episode-*.mcap")):
            try:
                return float(json.loads(episode_summary(f)["metadata"]["perception"])["flat_px"])
            except (LogError, KeyError, ValueError, OSError):
                continue
    return None
