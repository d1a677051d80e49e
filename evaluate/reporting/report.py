"""Reporting an evaluation: table.md (Table 1's, 2's or 3's layout, or a sweep's), table.csv,
summary.json, the coverage figure, filmstrips and videos, all rebuilt from the directory's logs
(evaluate.reporting.results reads them; evaluate.reporting.summary holds the statistics and formats)."""

from __future__ import annotations

import json
from pathlib import Path

from collect.recording.files import write_atomic
from collect.recording.log import LogError, episode_summary
from collect.recording.run_dir import EPISODES_DIR
from collect.recording.splits import stream_text
from evaluate.experiments.ablations import format_ablation_table
from evaluate.experiments.fold import write_fold_outputs
from evaluate.experiments.sweep import format_sweep_table
from evaluate.reporting import paper_numbers
from evaluate.reporting import summary as S
from evaluate.reporting.filmstrip import filmstrip_name, median_trial, write_filmstrip
from evaluate.reporting.plot import plot_coverage
from evaluate.reporting.results import (
    RESULTS_CSV,
    RESULTS_PARQUET,
    TABLE_MD,
    collect_rows,
    load_run,
    split_of,
    unreadable_warning,
    write_csv,
    write_parquet,
)
from evaluate.reporting.summary import OUTPUTS_NOTE, mean_sd, paper_pm
from evaluate.reporting.video import write_videos
from evaluate.running.protocol import StopRule
from evaluate.running.settings import EvaluationError, checkpoint_mark


def format_table(run: dict, rows: list[dict]) -> str:
    """table.md: the paper's Table 1 columns for flattening, ours beside the paper's."""
    proto = run["protocol"]
    rule = StopRule.from_dict(proto["threshold"])
    trials = int(proto["trials"])
    learned = {n for n, a in run["algorithms"].items() if "ckpt" in a["policy"]}
    intervals = S.bootstrap_intervals(run, rows)
    L = [
        "# Flattening (the paper's Table 1)",
        "",
        f"Ours: MuJoCo simulated cell, {trials} trials per algorithm from the same seeded crumples (trial i: "
        f"{stream_text(split_of(run), proto['seed'])}), at most {proto['max_actions']} actions, "
        f"stopping at {rule.describe()}. "
        "Paper: the real Google Reach cell, 10 trials, at most 100 actions, "
        "C = 45,000 px (96 % of its 47,000 px flat shirt).",
        "",
        "| Algorithm | Paper row | Trials | Start coverage % | paper | % Coverage (max) | paper | Actions | paper "
        "| Reached C | Actions to C (reached) | Time/Act (s, sim) | paper (s, real) | Wall/Act (s) | Dataset (paper) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    notes = []
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        row_name, p = paper_numbers.row_for(name)
        shown = row_name or "—"
        if name in paper_numbers.NOTES:
            notes.append(f"- `{name}` → {row_name}: {paper_numbers.NOTES[name]}.")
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
                    f"`{name}`"
                    + (f" ({' '.join(scoped)})" if scoped else "")
                    + checkpoint_mark(run["algorithms"][name]),
                    shown,
                    f"{len(mine)}/{trials}",
                    mean_sd([r["start_coverage"] for r in mine], 100),
                    paper_pm(paper_numbers.START_COVERAGE) + "†" if p else "—",
                    mean_sd([r["max_coverage"] for r in mine], 100) + S.ci(intervals[name]["max_coverage"], 100),
                    paper_pm(p.coverage) if p else "—",
                    mean_sd([r["actions"] for r in mine]) + S.ci(intervals[name]["actions"]),
                    paper_pm(p.actions) if p else "—",
                    f"{sum(r['reached'] for r in mine)}/{len(mine)}" if mine else "—",
                    mean_sd([r["actions_to_threshold"] for r in mine if r["reached"]]),
                    mean_sd([r["sim_seconds"] / r["actions"] for r in acted]),
                    paper_pm(p.time_per_action) if p else "—",
                    mean_sd([r["wall_seconds"] / r["actions"] for r in walls], digits=2),
                    dataset,
                ]
            )
            + " |"
        )
    L += [
        "",
        "Mean ± standard deviation (population) over the trials; "
        "[low, high]: the mean's paired bootstrap 95 % interval "
        "(percentile, 10,000 resamples of the trials from a fixed seed, the same resampled trials for every row). "
        "% Coverage is the maximum coverage of a trial as a "
        "percentage of the flat shirt's mask; Actions counts the actions executed (the maximum when C was never "
        "reached, as the paper counts them); Reached C counts trials that met the threshold; Time/Act is the simulated "
        "cell's clock per action (the paper's is the real robot's); Wall/Act is this machine's wall clock per action "
        "(crumple included). Dataset is the paper's training-set size (ours is not recorded in a checkpoint).",
        f"† the paper's start coverage is one figure for its protocol: {paper_numbers.START_COVERAGE[0]} % ± "
        f"{paper_numbers.START_COVERAGE[1]} % over {paper_numbers.START_COVERAGE_TRIALS} crumples of 6 actions "
        f"(ours: primitives.crumple_drops={proto['primitives'].get('crumple_drops')}).",
    ]
    if notes:
        L += ["", "\\* where ours is not the paper's algorithm:", *notes]
    L += paired_section(run, rows)
    L += S.paired_test_lines(S.paired_test(run, rows))
    first = run["algorithms"][run["policies"][0]] if run["policies"] else {}
    common = [o for o in first.get("overrides", []) if not o.lstrip("+~").startswith("policy.")]
    L += ["", f"Overrides (cell, primitives): {' '.join(common) if common else 'none'}. {OUTPUTS_NOTE}"]
    return "\n".join(L) + "\n"


def paired_section(run: dict, rows: list[dict]) -> list[str]:
    """table.md's paired comparison of every algorithm with the reference: per-trial differences."""
    ref = S.reference_of(run)
    if ref is None or len(run["policies"]) < 2:
        return []
    intervals = S.bootstrap_intervals(run, rows)
    L = [
        "",
        f"## Paired comparison with `{ref}`",
        "",
        f"Per-trial differences (algorithm − `{ref}`) over the trials both have, "
        "mean ± sd [paired bootstrap 95 % interval of "
        "the mean difference]: trial i of every algorithm starts from the same crumple, "
        "so each difference compares the two on "
        "one start. The reference is the first algorithm listed, or `--reference NAME`.",
        "",
        "| Algorithm | Pairs | Δ % Coverage (max) | Δ Actions |",
        "| --- | --- | --- | --- |",
    ]
    for name in run["policies"]:
        if name == ref:
            L.append(f"| `{name}` | reference | — | — |")
            continue
        cov, act = S.paired(rows, name, ref, "max_coverage", 100), S.paired(rows, name, ref, "actions")
        d_cov = S.pm(cov, sign=True) + S.ci(intervals[name]["d_max_coverage"], 100, sign=True)
        d_act = S.pm(act, sign=True) + S.ci(intervals[name]["d_actions"], sign=True)
        L.append(f"| `{name}` | {cov[2]} | {d_cov} | {d_act} |")
    return L


def write_outputs(out: Path, video: bool = False) -> dict:
    """Every output of DIR from its run.json, logs and timing files: results.csv, results.parquet,
    table.md, table.csv, summary.json, coverage_vs_time.png/.svg and filmstrip-<algorithm>.png (a
    folding evaluation's: evaluate.experiments.fold's, without the figure); with `video`, each trial's MP4
    (evaluate.reporting.video). table.md: Table 1's layout, an ablation evaluation's Table 3's, a sweep's one
    row per job. Returns figures: `table`, `rows`, `plot`, `summary` and `performance` (lines to
    print), `unreadable` (one warning line per trial left out)."""

    out = Path(out)
    run = load_run(out)
    if run["evaluation"] == "fold":
        figures = write_fold_outputs(out)
    else:
        got = collect_rows(out, run)
        rows = got.rows
        write_csv(out / RESULTS_CSV, rows)
        write_parquet(out / RESULTS_PARQUET, rows)
        if run["evaluation"] == "ablations":
            table = format_ablation_table(run, rows)
        elif run["evaluation"] == "sweep":
            table = format_sweep_table(run, rows)
        else:
            table = format_table(run, rows)
        test = S.paired_test(run, rows)
        if (
            run["evaluation"] != "flatten"
        ):  # format_table puts it under its paired comparison; the others' tables end here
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
        files = {
            "results": [RESULTS_CSV, RESULTS_PARQUET],
            "table": [TABLE_MD, S.TABLE_CSV],
            "figure": plot,
            "filmstrips": strips,
        }
        S.write_table_csv(out, stats, S.FLATTEN_TABLE + (S.SWEEP_EXTRA if run["evaluation"] == "sweep" else []))
        S.write_summary(
            out,
            run,
            stats,
            rows,
            got.unreadable,
            files,
            got.log_commits,
            {"paired_test": test, "bootstrap": S.BOOTSTRAP},
        )
        figures = {
            "rows": len(rows),
            "table": table,
            "plot": ", ".join(plot + list(strips.values())) or "none",
            "stats": stats,
            "unreadable": got.unreadable,
            "notes": notes,
        }
    figures["summary"] = S.summary_lines(run, figures["stats"])
    figures["performance"] = S.performance_lines(figures["stats"])
    skip = {u["log"] for u in figures["unreadable"]}
    figures["unreadable"] = [unreadable_warning(u) for u in figures["unreadable"]] + figures.pop("notes", [])
    if video:
        figures["videos"] = _videos(out, run, skip)
    return figures


def _videos(out: Path, run: dict, skip: set[str] = frozenset()) -> str:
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
