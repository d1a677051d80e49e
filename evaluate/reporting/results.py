"""Results of an evaluation, from its directory's logs alone: one row per trial, and the files they go into.

One row per complete trial log (`DIR/logs/<algorithm>/episodes/episode-<trial>.mcap`), read
with `collect.recording.log.episode_summary` (no image is decoded, except the first one of a trial that
executed no action). The stop rule of `DIR/run.json` is applied to the logged coverage of every
observation, so `reached` and `actions_to_threshold` are what the live run decided. A
complete-looking log that does not read (truncated, zeroed) is left out and reported as unreadable;
the rest is read. The timing files (`trials.jsonl`) give each trial's wall clock and its policy's
deciding time, which the deterministic logs do not hold.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from collect.cell.perception import GarmentPerception
from collect.recording.files import replacing, write_atomic
from collect.recording.log import LogError, decode_png, episode_summary, read_rgb_png
from collect.recording.run_dir import EPISODES_DIR, episode_name
from collect.recording.splits import UNRECORDED
from evaluate.running.protocol import StopRule
from evaluate.running.settings import EVALUATIONS, EvaluationError, UsageError
from evaluate.running.trials import read_timings

RUN_FILE = "run.json"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"
TABLE_MD = "table.md"

# (column, pyarrow type name, what it is) — docs/evaluate.md lists the same.
COLUMNS = [
    ("algorithm", "string", "the policy (conf/policy/<name>.yaml)"),
    ("trial", "int64", "trial index i; the episode is seeded default_rng([seed, i])"),
    ("seed", "int64", "the evaluation's --seed"),
    (
        "split",
        "string",
        "the start states' split (run.json protocol.split: train, val or test; unrecorded if it has none)",
    ),
    ("start_coverage", "float64", "coverage of o_0 (after the crumple), fraction of the flat shirt"),
    ("max_coverage", "float64", "the highest coverage of o_0..o_T"),
    ("final_coverage", "float64", "coverage of o_T"),
    ("start_coverage_px", "int64", "o_0's mask pixels"),
    ("max_coverage_px", "int64", "the most mask pixels of o_0..o_T"),
    ("final_coverage_px", "int64", "o_T's mask pixels"),
    ("actions", "int64", "actions executed (T)"),
    ("reached", "bool", "whether an observation met the threshold"),
    (
        "actions_to_threshold",
        "int64",
        "actions before the first observation at the threshold; "
        "the maximum actions when never (the paper's convention)",
    ),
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
        raise UsageError(
            f"{out}: no {RUN_FILE} of an evaluation here (expected the --out of python -m evaluate flatten)"
        )
    try:
        run = json.loads(path.read_text())
    except ValueError as err:
        raise UsageError(f"{path}: unreadable ({err})") from None
    if not isinstance(run, dict) or run.get("evaluation") not in EVALUATIONS or "protocol" not in run:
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
    return (
        f"warning: {u['algorithm']} trial {u['trial']}: {u['log']} is unreadable ({u['reason']}); "
        "left out of the results "
        "(re-run the evaluation's command to run it again)"
    )


def trial_row(
    out: Path, algorithm: str, path: Path, rule: StopRule, timings: dict[int, dict], max_actions: int | None = None
) -> tuple[dict, dict]:
    """One trial's row and its trace: coverage o_0..o_T (`coverage`), the simulated clock at each
    (`times`, 0 at o_0) and the log's git commit. `max_actions`: actions_to_threshold of a trial
    that never reached C (default: its own actions)."""
    try:
        info = episode_summary(path)
    except (LogError, OSError, ValueError) as err:
        raise UnreadableLog(
            f"{path}: a complete-looking trial log that does not read ({err}); move it away and re-run"
        ) from err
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
    times: dict[str, list[list[float]]] = field(
        default_factory=dict
    )  # algorithm -> each trial's simulated clock at o_0..o_T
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
    import pyarrow as pa  # at call time: keeps pyarrow out of start-up
    import pyarrow.parquet as pq  # at call time: keeps pyarrow out of start-up

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([(c, types[t]) for c, t, _ in columns])
    table = pa.Table.from_pylist(rows, schema=schema)
    with replacing(path) as tmp:
        pq.write_table(table, tmp)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---- the table -----------------------------------------------------------------------------
