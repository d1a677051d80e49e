"""`python -m evaluate fold`: the paper's folding evaluation (Table 2), from DIR's logs.

Trials run as the flattening ones do (`evaluate.running.run`: paired seeds, crash-safe logs, resume); a
folding trial starts from the flat shirt at a seeded random rigid pose (the same poses for every
algorithm; A-ASM from the crumple) and ends with the policy's last fold. Before the trials, the
cell's fold demonstration is recorded once into `DIR/goal.npz` (the GOAL the metrics compare
against; a real cell gives a recorded one with `--demo`). Results:

- `results.csv` / `.parquet`: one row per trial (`FOLD_COLUMNS`): the fold IoU against GOAL after
  the best rigid transform, the wrinkle penalty, actions, times.
- `table.md`: Table 2's columns (IoU, Wrinkle, Actions, Time/Act) beside the paper's, with a GOAL
  row: the GOAL against itself after a seeded random rigid move, and its own wrinkle penalty.
- `table.csv`, `summary.json`: the table as data, and everything machine-readable (evaluate.reporting.summary).
- `filmstrip-<algorithm>.png`: o_0 .. o_T of the algorithm's median trial by IoU (evaluate.reporting.filmstrip).

A complete-looking log that does not read is left out and reported as unreadable; the rest is built.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from collect.cell.perception import (
    GarmentPerception,
    center_of_mass,
    rigid_matrix,
    warp_mask,
)
from collect.compose import make_cell
from collect.policies.folding import FoldDemonstration, FoldError
from collect.recording.files import replacing, write_atomic
from collect.recording.log import LogError, read_episode
from collect.recording.run_dir import EPISODES_DIR, episode_name
from collect.recording.splits import UNRECORDED, stream_text
from evaluate.reporting import paper_numbers
from evaluate.reporting import summary as S
from evaluate.reporting.filmstrip import filmstrip_name, median_trial, write_filmstrip
from evaluate.reporting.fold_metrics import fold_iou, wrinkle_penalty
from evaluate.reporting.results import (
    RESULTS_CSV,
    RESULTS_PARQUET,
    TABLE_MD,
    UnreadableLog,
    load_run,
    per_action,
    timing,
    unreadable_entry,
    write_csv,
    write_parquet,
)
from evaluate.running.settings import EvaluationError, UsageError, checkpoint_mark
from evaluate.running.trials import read_timings

GOAL_FILE = "goal.npz"

FOLD_COLUMNS = [
    ("algorithm", "string", "the policy (conf/policy/<name>.yaml)"),
    ("trial", "int64", "trial index i; the episode is seeded from (split, seed, i): collect.recording.splits"),
    ("seed", "int64", "the evaluation's --seed"),
    ("start", "string", "the start state: flat_pose (A-ASM: crumpled)"),
    ("start_coverage", "float64", "coverage of o_0, fraction of the flat shirt"),
    ("final_coverage", "float64", "coverage of o_T"),
    ("iou", "float64", "IoU of o_T's mask and the GOAL mask after the best rigid transform of the GOAL"),
    ("iou_theta_deg", "float64", "that transform's rotation"),
    ("wrinkle", "float64", "o_T's wrinkle penalty (Canny edges / eroded interior)"),
    ("actions", "int64", "actions executed (T)"),
    ("ended", "string", "why the episode ended: goal (the last fold), max_actions, unstable: ..."),
    ("sim_seconds", "float64", "the cell's clock summed over the actions"),
    ("wall_seconds", "float64", "wall-clock seconds of the trial (null if not recorded)"),
    ("policy_seconds", "float64", "wall-clock seconds the policy spent deciding (policy.act; null if not recorded)"),
    ("sim_s_per_action", "float64", "sim_seconds / actions"),
    ("wall_s_per_action", "float64", "wall_seconds / actions (null if not recorded)"),
    ("policy_s_per_action", "float64", "policy_seconds / actions (null if not recorded)"),
    ("log", "string", "the trial's episode log, relative to DIR"),
]


def ensure_goal(out: Path, cell_cfg: dict, primitives: dict, demo: Path | None = None) -> FoldDemonstration:
    """DIR's GOAL: kept once written; else the given demonstration file, else recorded on the cell."""

    path = Path(out) / GOAL_FILE
    if path.is_file():
        return FoldDemonstration.load(path)
    try:
        if demo is not None:
            d = FoldDemonstration.load(demo)
        else:
            with make_cell(cell_cfg) as cell:
                d = FoldDemonstration.record(cell, primitives)
    except FoldError as err:
        raise UsageError(str(err)) from None
    with replacing(path) as tmp:
        d.save(tmp)
    return d


def goal_scores(goal: FoldDemonstration, seed: int) -> dict:
    """The GOAL row: GOAL against itself after a seeded random rigid move, and its wrinkle."""
    rng = np.random.default_rng([seed, 999])
    g = goal.goal_mask
    c = center_of_mass(g)
    moved = warp_mask(g, rigid_matrix(float(rng.uniform(0, 360)), c, c + rng.uniform(-30, 30, 2)))
    return {"iou": fold_iou(moved, g)[0], "wrinkle": wrinkle_penalty(goal.goal_rgb, g)}


def _trial(out: Path, algorithm: str, start: str, path: Path, goal: np.ndarray, timings: dict) -> tuple[dict, str]:
    """One trial's row and its log's git commit."""
    try:
        ep = read_episode(path, salvage=False)
    except (LogError, OSError, ValueError) as err:
        raise UnreadableLog(
            f"{path}: a complete-looking trial log that does not read ({err}); move it away and re-run"
        ) from err
    meta = ep.config
    perception = GarmentPerception.from_dict(meta["perception"])
    frames = ([ep.steps[0].observation.rgb] + [s.next_observation.rgb for s in ep.steps]) if ep.steps else []
    if not frames:
        raise EvaluationError(f"{path}: a trial with no action; its log holds nothing to score")
    final = frames[-1]
    mask = perception.mask(final)
    score, t = fold_iou(mask, goal)
    trial = int(meta["episode_index"])
    wall, policy = timing(timings, trial, "wall_seconds"), timing(timings, trial, "policy_seconds")
    sim = float(sum(float(s.record["sim_seconds"]) for s in ep.steps))
    row = {
        "algorithm": algorithm,
        "trial": trial,
        "seed": int(meta["seed"]),
        "start": start,
        "start_coverage": float(ep.steps[0].record["coverage_before"]),
        "final_coverage": float(ep.steps[-1].record["coverage_after"]),
        "iou": score,
        "iou_theta_deg": float(t["theta_deg"]),
        "wrinkle": wrinkle_penalty(final, mask),
        "actions": len(ep.steps),
        "ended": ep.summary.get("ended", ""),
        "sim_seconds": sim,
        "wall_seconds": wall,
        "policy_seconds": policy,
        "sim_s_per_action": per_action(sim, len(ep.steps)),
        "wall_s_per_action": per_action(wall, len(ep.steps)),
        "policy_s_per_action": per_action(policy, len(ep.steps)),
        "log": path.relative_to(out).as_posix(),
    }
    return row, str(meta.get("git_commit", ""))


def format_fold_table(run: dict, rows: list[dict], goal: dict) -> str:
    proto = run["protocol"]
    trials = int(proto["trials"])
    p_goal = paper_numbers.TABLE2["GOAL"]
    L = [
        "# Folding (the paper's Table 2)",
        "",
        f"Ours: MuJoCo simulated cell, {trials} trials per algorithm from the flat shirt at the same seeded random "
        f"rigid poses (trial i: {stream_text(proto.get('split', UNRECORDED), proto['seed'])}; "
        "A-ASM from the seeded crumple), ending with the policy's last fold. "
        f"Paper: the real Google Reach cell, {paper_numbers.FOLD_TRIALS} trials from a flat shirt "
        "(flattened by a person; A-ASM by LP0AP1).",
        "",
        "| Algorithm | Paper row | Trials | IoU (↑) | paper | Wrinkle (↓) | paper | Actions | paper "
        "| Time/Act (s, sim) | paper (s, real) | Wall/Act (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        f"| GOAL | GOAL | — | {goal['iou']:.2f} | {p_goal.iou[0]:.2f} "
        f"| {goal['wrinkle']:.3f} | {p_goal.wrinkle[0]:.3f} | N/A | N/A | N/A | N/A | N/A |",
    ]
    notes = []
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        row_name = paper_numbers.FOLD_ROW.get(name)
        p = paper_numbers.TABLE2.get(row_name) if row_name else None
        shown = row_name or "—"
        if name in paper_numbers.FOLD_NOTES:
            notes.append(f"- `{name}` → {row_name}: {paper_numbers.FOLD_NOTES[name]}.")
            shown += "*"
        acted = [r for r in mine if r["actions"] > 0]
        walls = [r for r in acted if r["wall_seconds"] is not None]

        def pm(pair, d=2):
            return f"{pair[0]:.{d}f} ± {pair[1]:.{d}f}" if pair else "—"

        L.append(
            "| "
            + " | ".join(
                [
                    f"`{name}`" + checkpoint_mark(run["algorithms"][name]),
                    shown,
                    f"{len(mine)}/{trials}",
                    S.mean_sd([r["iou"] for r in mine], digits=2),
                    pm(p.iou) if p else "—",
                    S.mean_sd([r["wrinkle"] for r in mine], digits=3),
                    pm(p.wrinkle, 3) if p else "—",
                    S.mean_sd([r["actions"] for r in mine]),
                    pm(p.actions, 1) if p else "—",
                    S.mean_sd([r["sim_seconds"] / r["actions"] for r in acted]),
                    pm(p.time_per_action, 1) if p else "—",
                    S.mean_sd([r["wall_seconds"] / r["actions"] for r in walls], digits=2),
                ]
            )
            + " |"
        )
    L += [
        "",
        "Mean ± standard deviation (population) over the trials. IoU: of the final garment mask and the GOAL mask "
        "after "
        "the GOAL's best rigid transform (1° sweep, then local refinement); GOAL's own row is the GOAL against itself "
        "after a seeded random rigid move. Wrinkle: the fraction of the mask's interior (eroded 10 px) "
        "that Canny marks "
        "as edges (evaluate/reporting/fold_metrics.py). Time/Act is the simulated cell's clock per action.",
    ]
    if notes:
        L += ["", "\\* where ours is not the paper's algorithm:", *notes]
    return "\n".join(L) + "\n"


def write_fold_outputs(out: Path) -> dict:
    """DIR's folding outputs; figures as evaluate.reporting.report.write_outputs returns them (`stats`:
    table.csv's rows)."""
    out = Path(out)
    run = load_run(out)
    goal_demo = FoldDemonstration.load(out / GOAL_FILE) if (out / GOAL_FILE).is_file() else None
    if goal_demo is None:
        raise UsageError(f"{out}: no {GOAL_FILE}; it is written before a folding evaluation's first trial")
    goal_mask = goal_demo.goal_mask
    rows, strips, unreadable, commits, notes = [], {}, [], [], []
    for name in run["policies"]:
        alg = run["algorithms"][name]
        run_dir = out / alg["logs"]
        timings = read_timings(run_dir)
        mine = []
        for i in range(int(run["protocol"]["trials"])):
            path = run_dir / EPISODES_DIR / episode_name(i)
            if not path.is_file():
                continue
            try:
                row, commit = _trial(out, name, alg.get("start", "flat_pose"), path, goal_mask, timings)
            except UnreadableLog as err:
                unreadable.append(unreadable_entry(out, name, i, path, err.__cause__ or err))
                continue
            rows.append(row)
            mine.append(row)
            commits.append(commit)
        if mine:
            r = median_trial([(x["iou"], x["trial"], x) for x in mine])
            try:
                strips[name] = write_filmstrip(out / filmstrip_name(name), out / r["log"])
            except EvaluationError as err:
                notes.append(f"warning: {filmstrip_name(name)}: not made ({str(err).splitlines()[0]})")
    write_csv(out / RESULTS_CSV, rows, FOLD_COLUMNS)
    write_parquet(out / RESULTS_PARQUET, rows, FOLD_COLUMNS)
    goal = goal_scores(goal_demo, int(run["protocol"]["seed"]))
    table = format_fold_table(run, rows, goal) + S.unreadable_note(unreadable)
    write_atomic(out / TABLE_MD, table)
    stats = S.fold_stats(run, rows, unreadable, goal)
    files = {
        "results": [RESULTS_CSV, RESULTS_PARQUET],
        "table": [TABLE_MD, S.TABLE_CSV],
        "goal": GOAL_FILE,
        "filmstrips": strips,
    }
    S.write_table_csv(out, stats, S.FOLD_TABLE)
    S.write_summary(out, run, stats, rows, unreadable, files, commits, {"goal": {k: float(v) for k, v in goal.items()}})
    return {
        "rows": len(rows),
        "table": table,
        "plot": ", ".join(strips.values()) or "none",
        "stats": stats,
        "unreadable": unreadable,
        "notes": notes,
    }
