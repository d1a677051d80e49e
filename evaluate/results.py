"""Results of a flattening evaluation, from its directory's logs alone: rows, tables, figure, filmstrips.

One row per complete trial log (`DIR/logs/<algorithm>/episodes/episode-<trial>.mcap`), read
with `collect.log.episode_summary` (no image is decoded, except the first one of a trial that
executed no action). The stop rule of `DIR/run.json` is applied to the logged coverage of every
observation, so `reached` and `actions_to_threshold` are what the live run decided. A
complete-looking log that does not read (truncated, zeroed) is left out and reported as unreadable;
the rest is built. The timing files (`trials.jsonl`) give each trial's wall clock and its policy's
deciding time, which the deterministic logs do not hold.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from collect.collector import EPISODES_DIR, episode_name
from collect.files import replacing, write_atomic
from collect.log import LogError, decode_png, episode_summary, read_rgb_png
from collect.perception import GarmentPerception
from collect.splits import UNRECORDED, stream_text
from evaluate import paper
from evaluate.protocol import StopRule
from evaluate.settings import EVALUATIONS, EvaluationError, UsageError, checkpoint_mark
from evaluate.trials import read_timings

RUN_FILE = "run.json"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"
TABLE_MD = "table.md"

# (column, pyarrow type name, what it is) — docs/evaluate.md lists the same.
COLUMNS = [
    ("algorithm", "string", "the policy (conf/policy/<name>.yaml)"),
    ("trial", "int64", "trial index i; the episode is seeded default_rng([seed, i])"),
    ("seed", "int64", "the evaluation's --seed"),
    ("split", "string", "the start states' split (run.json protocol.split: train, val or test; unrecorded if it has none)"),
    ("start_coverage", "float64", "coverage of o_0 (after the crumple), fraction of the flat shirt"),
    ("max_coverage", "float64", "the highest coverage of o_0..o_T"),
    ("final_coverage", "float64", "coverage of o_T"),
    ("start_coverage_px", "int64", "o_0's mask pixels"),
    ("max_coverage_px", "int64", "the most mask pixels of o_0..o_T"),
    ("final_coverage_px", "int64", "o_T's mask pixels"),
    ("actions", "int64", "actions executed (T)"),
    ("reached", "bool", "whether an observation met the threshold"),
    ("actions_to_threshold", "int64", "actions before the first observation at the threshold; the maximum actions when never (the paper's convention)"),
    ("ended", "string", "why the episode ended: goal, max_actions, unstable: ..."),
    ("threshold", "string", "the stop rule: coverage>=0.96 or coverage_px>=45000"),
    ("sim_seconds", "float64", "the cell's clock summed over the actions (not the crumple)"),
    ("wall_seconds", "float64", "wall-clock seconds of the trial (crumple included; null if not recorded)"),
    ("policy_seconds", "float64", "wall-clock seconds the policy spent deciding (policy.act; null if not recorded)"),
    ("sim_s_per_action", "float64", "sim_seconds / actions (null without an action)"),
    ("wall_s_per_action", "float64", "wall_seconds / actions (null without an action or a recorded time)"),
    ("policy_s_per_action", "float64", "policy_seconds / actions (null without an action or a recorded time)"),
    ("log", "string", "the trial's episode log, relative to DIR"),
]


def split_of(run: dict) -> str:
    """The split the evaluation's start states were drawn from (run.json's protocol.split; older ones have none)."""
    return run["protocol"].get("split") or UNRECORDED


def per_action(seconds, actions: int) -> float | None:
    return None if seconds is None or not actions else float(seconds) / actions


def timing(timings: dict[int, dict], trial: int, key: str) -> float | None:
    v = timings.get(trial, {}).get(key)
    return None if v is None else float(v)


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


class UnreadableLog(EvaluationError):
    """A complete-looking trial log that does not read; the message is one line."""


def unreadable_entry(out: Path, algorithm: str, trial: int, path: Path, err: BaseException) -> dict:
    """What summary.json and the warning say of an unreadable trial log (its path relative to DIR)."""
    rel = Path(path).relative_to(out).as_posix()
    reason = (str(err).strip().splitlines() or [type(err).__name__])[0].replace(f"{path}: ", "")
    return {"algorithm": algorithm, "trial": trial, "log": rel, "reason": reason}


def unreadable_warning(u: dict) -> str:
    return (f"warning: {u['algorithm']} trial {u['trial']}: {u['log']} is unreadable ({u['reason']}); left out of the results "
            "(re-run the evaluation's command to run it again)")


def trial_row(out: Path, algorithm: str, path: Path, rule: StopRule, timings: dict[int, dict], max_actions: int | None = None) -> tuple[dict, dict]:
    """One trial's row and its trace: coverage o_0..o_T (`coverage`), the simulated clock at each
    (`times`, 0 at o_0) and the log's git commit. `max_actions`: actions_to_threshold of a trial
    that never reached C (default: its own actions)."""
    try:
        info = episode_summary(path)
    except (LogError, OSError, ValueError) as err:
        raise UnreadableLog(f"{path}: a complete-looking trial log that does not read ({err}); move it away and re-run") from err
    meta, steps = info["metadata"], info["steps"]
    if steps:
        cov = [float(steps[0]["coverage_before"])] + [float(s["coverage_after"]) for s in steps]
        px = [int(steps[0]["coverage_before_px"])] + [int(s["coverage_after_px"]) for s in steps]
    else:
        c0, p0 = _first_coverage(path, json.loads(meta["perception"]))
        cov, px = [c0], [p0]
    hits = [k for k in range(len(cov)) if rule.reached(cov[k], px[k])]
    trial = int(meta["episode_index"])
    wall, policy = timing(timings, trial, "wall_seconds"), timing(timings, trial, "policy_seconds")
    sim = [float(s["sim_seconds"]) for s in steps]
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
        "actions_to_threshold": hits[0] if hits else (len(steps) if max_actions is None else int(max_actions)),
        "ended": info["summary"].get("ended", ""),
        "threshold": rule.label,
        "sim_seconds": float(sum(sim)),
        "wall_seconds": wall,
        "policy_seconds": policy,
        "sim_s_per_action": per_action(sum(sim), len(steps)),
        "wall_s_per_action": per_action(wall, len(steps)),
        "policy_s_per_action": per_action(policy, len(steps)),
        "log": path.relative_to(out).as_posix(),
    }
    return row, {"coverage": cov, "times": [0.0, *np.cumsum(sim).tolist()], "git_commit": meta.get("git_commit", "")}


@dataclass
class Collected:
    rows: list[dict] = field(default_factory=list)  # one per readable trial, run.json's algorithm order, trial order
    curves: dict[str, list[list[float]]] = field(default_factory=dict)  # algorithm -> each trial's coverage o_0..o_T
    times: dict[str, list[list[float]]] = field(default_factory=dict)  # algorithm -> each trial's simulated clock at o_0..o_T
    unreadable: list[dict] = field(default_factory=list)  # unreadable_entry() of each trial left out
    log_commits: list[str] = field(default_factory=list)  # the trial logs' git commits


def collect_rows(out: Path, run: dict) -> Collected:
    """Rows of every complete, readable trial, their curves, and the unreadable trials."""
    out = Path(out)
    rule = StopRule.from_dict(run["protocol"]["threshold"])
    trials = int(run["protocol"]["trials"])
    max_actions = int(run["protocol"]["max_actions"])
    split = split_of(run)
    got = Collected()
    for name in run["policies"]:
        run_dir = out / run["algorithms"][name]["logs"]
        timings = read_timings(run_dir)
        got.curves[name], got.times[name] = [], []
        for i in range(trials):
            path = run_dir / EPISODES_DIR / episode_name(i)
            if not path.is_file():
                continue
            try:
                row, trace = trial_row(out, name, path, rule, timings, max_actions)
            except UnreadableLog as err:
                got.unreadable.append(unreadable_entry(out, name, i, path, err.__cause__ or err))
                continue
            got.rows.append({**row, "split": split})
            got.curves[name].append(trace["coverage"])
            got.times[name].append(trace["times"])
            got.log_commits.append(trace["git_commit"])
    return got


# ---- files -----------------------------------------------------------------------------------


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
    write_atomic(path, buf.getvalue())


def write_parquet(path: Path, rows: list[dict], columns=COLUMNS) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([(c, types[t]) for c, t, _ in columns])
    table = pa.Table.from_pylist(rows, schema=schema)
    with replacing(path) as tmp:
        pq.write_table(table, tmp)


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
    from evaluate.summary import bootstrap_intervals, ci, paired_test, paired_test_lines

    proto = run["protocol"]
    rule = StopRule.from_dict(proto["threshold"])
    trials = int(proto["trials"])
    learned = {n for n, a in run["algorithms"].items() if "ckpt" in a["policy"]}
    intervals = bootstrap_intervals(run, rows)
    L = [
        "# Flattening (the paper's Table 1)",
        "",
        f"Ours: MuJoCo simulated cell, {trials} trials per algorithm from the same seeded crumples (trial i: "
        f"{stream_text(split_of(run), proto['seed'])}), at most {proto['max_actions']} actions, stopping at {rule.describe()}. "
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
                    f"`{name}`" + (f" ({' '.join(scoped)})" if scoped else "") + checkpoint_mark(run["algorithms"][name]),
                    shown,
                    f"{len(mine)}/{trials}",
                    _ms([r["start_coverage"] for r in mine], 100),
                    _pm(paper.START_COVERAGE) + "†" if p else "—",
                    _ms([r["max_coverage"] for r in mine], 100) + ci(intervals[name]["max_coverage"], 100),
                    _pm(p.coverage) if p else "—",
                    _ms([r["actions"] for r in mine]) + ci(intervals[name]["actions"]),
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
        "Mean ± standard deviation (population) over the trials; [low, high]: the mean's paired bootstrap 95 % interval "
        "(percentile, 10,000 resamples of the trials from a fixed seed, the same resampled trials for every row). "
        "% Coverage is the maximum coverage of a trial as a "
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
    L += paired_section(run, rows)
    L += paired_test_lines(paired_test(run, rows))
    first = run["algorithms"][run["policies"][0]] if run["policies"] else {}
    common = [o for o in first.get("overrides", []) if not o.lstrip("+~").startswith("policy.")]
    L += ["", f"Overrides (cell, primitives): {' '.join(common) if common else 'none'}. {OUTPUTS_NOTE}"]
    return "\n".join(L) + "\n"


OUTPUTS_NOTE = ("Per-trial rows: results.csv; this table as data: table.csv, summary.json; curves: coverage_vs_time.png (.svg); "
                "the median trial of each algorithm: filmstrip-<algorithm>.png.")


def paired_section(run: dict, rows: list[dict]) -> list[str]:
    """table.md's paired comparison of every algorithm with the reference: per-trial differences."""
    from evaluate.summary import bootstrap_intervals, ci, paired, pm, reference_of

    ref = reference_of(run)
    if ref is None or len(run["policies"]) < 2:
        return []
    intervals = bootstrap_intervals(run, rows)
    L = ["", f"## Paired comparison with `{ref}`", "",
         f"Per-trial differences (algorithm − `{ref}`) over the trials both have, mean ± sd [paired bootstrap 95 % interval of "
         "the mean difference]: trial i of every algorithm starts from the same crumple, so each difference compares the two on "
         "one start. The reference is the first algorithm listed, or `--reference NAME`.", "",
         "| Algorithm | Pairs | Δ % Coverage (max) | Δ Actions |", "| --- | --- | --- | --- |"]
    for name in run["policies"]:
        if name == ref:
            L.append(f"| `{name}` | reference | — | — |")
            continue
        cov, act = paired(rows, name, ref, "max_coverage", 100), paired(rows, name, ref, "actions")
        d_cov = pm(cov, sign=True) + ci(intervals[name]["d_max_coverage"], 100, sign=True)
        d_act = pm(act, sign=True) + ci(intervals[name]["d_actions"], sign=True)
        L.append(f"| `{name}` | {cov[2]} | {d_cov} | {d_act} |")
    return L


def write_outputs(out: Path, video: bool = False) -> dict:
    """Every output of DIR from its run.json, logs and timing files: results.csv, results.parquet,
    table.md, table.csv, summary.json, coverage_vs_time.png/.svg and filmstrip-<algorithm>.png (a
    folding evaluation's: evaluate.fold's, without the figure); with `video`, each trial's MP4
    (evaluate.video). table.md: Table 1's layout, an ablation evaluation's Table 3's, a sweep's one
    row per job. Returns figures: `table`, `rows`, `plot`, `summary` and `performance` (lines to
    print), `unreadable` (one warning line per trial left out)."""
    from evaluate import summary as S
    from evaluate.filmstrip import filmstrip_name, median_trial, write_filmstrip
    from evaluate.plot import plot_coverage

    out = Path(out)
    run = load_run(out)
    if run["evaluation"] == "fold":
        from evaluate.fold import write_fold_outputs

        figures = write_fold_outputs(out)
    else:
        got = collect_rows(out, run)
        rows = got.rows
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
        test = S.paired_test(run, rows)
        if run["evaluation"] != "flatten":  # format_table puts it under its paired comparison; the others' tables end here
            table += "\n".join(S.paired_test_lines(test)) + ("\n" if test else "")
        table += S.unreadable_note(got.unreadable)
        write_atomic(out / TABLE_MD, table)
        rule = StopRule.from_dict(run["protocol"]["threshold"])
        flat_px = _flat_px(out, run)
        level = rule.value if rule.rule == "fraction" else (rule.value / flat_px if flat_px else None)
        plot = plot_coverage(out, got.curves, got.times, level, int(run["protocol"]["max_actions"]))
        strips, notes = {}, []
        for name in run["policies"]:
            mine = [r for r in rows if r["algorithm"] == name]
            if mine:  # the median by actions to C (the maximum when never reached), then the highest coverage
                r = median_trial([(x["actions_to_threshold"], -x["max_coverage"], x["trial"], x) for x in mine])
                try:
                    strips[name] = write_filmstrip(out / filmstrip_name(name), out / r["log"])
                except EvaluationError as err:  # its images do not decode though its records read
                    notes.append(f"warning: {filmstrip_name(name)}: not made ({str(err).splitlines()[0]})")
        stats = S.flatten_stats(run, rows, got.unreadable)
        files = {"results": [RESULTS_CSV, RESULTS_PARQUET], "table": [TABLE_MD, S.TABLE_CSV], "figure": plot, "filmstrips": strips}
        S.write_table_csv(out, stats, S.FLATTEN_TABLE + (S.SWEEP_EXTRA if run["evaluation"] == "sweep" else []))
        S.write_summary(out, run, stats, rows, got.unreadable, files, got.log_commits, {"paired_test": test, "bootstrap": S.BOOTSTRAP})
        figures = {"rows": len(rows), "table": table, "plot": ", ".join(plot + list(strips.values())) or "none", "stats": stats,
                   "unreadable": got.unreadable, "notes": notes}
    figures["summary"] = S.summary_lines(run, figures["stats"])
    figures["performance"] = S.performance_lines(figures["stats"])
    skip = {u["log"] for u in figures["unreadable"]}
    figures["unreadable"] = [unreadable_warning(u) for u in figures["unreadable"]] + figures.pop("notes", [])
    if video:
        figures["videos"] = _videos(out, run, skip)
    return figures


def _videos(out: Path, run: dict, skip: set[str] = frozenset()) -> str:
    from evaluate.video import write_videos

    return write_videos(out, run, skip)


def _flat_px(out: Path, run: dict) -> float | None:
    """The cell's flat-shirt pixels, from the first trial log's perception (for the px rule's line)."""
    for name in run["policies"]:
        for f in sorted((out / run["algorithms"][name]["logs"] / EPISODES_DIR).glob("episode-*.mcap")):
            try:
                return float(json.loads(episode_summary(f)["metadata"]["perception"])["flat_px"])
            except (LogError, KeyError, ValueError, OSError):
                continue
    return None
