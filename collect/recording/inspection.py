"""`python -m collect inspect DIR`: what a run directory holds, without decoding images."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from collect.recording.log import PART_SUFFIX, LogError, episode_summary, read_episode
from collect.recording.run_dir import CRASHED_DIR, EPISODES_DIR, RUN_FILE


def inspect_run(out: Path) -> dict:
    out = Path(out)
    if not out.is_dir():
        what = "not a directory" if out.exists() else "no such run directory"
        raise SystemExit(f"error: {out}: {what}; expected a run directory (the --out of python -m collect <policy>)")
    episodes_dir = out / EPISODES_DIR if (out / EPISODES_DIR).is_dir() else out
    report: dict = {
        "dir": str(out),
        "episodes": 0,
        "transitions": 0,
        "policies": {},
        "crashed": [],
        "unreadable": [],
        "set_aside": [],
    }
    run_file = out / RUN_FILE
    if run_file.exists():
        try:
            spec = json.loads(run_file.read_text())
        except (OSError, ValueError) as err:
            raise SystemExit(f"error: {run_file}: unreadable ({err}); not the run.json of a collection run") from None
        if not isinstance(spec, dict):
            raise SystemExit(
                f"error: {run_file}: a JSON {type(spec).__name__}, not the run.json of a collection run (an object)"
            )
        report["target_transitions"] = spec.get("n")
        report["seed"] = spec.get("seed")
    per_policy = defaultdict(
        lambda: {"episodes": 0, "transitions": 0, "start": [], "final": [], "max": [], "missed": 0}
    )
    for f in sorted(episodes_dir.glob("*.mcap")):
        try:
            info = episode_summary(f)
        except LogError as err:
            report["unreadable"].append(f"{f.name}: {err}")
            continue
        steps = info["steps"]
        policy = info["metadata"].get("policy_name", "?")
        p = per_policy[policy]
        p["episodes"] += 1
        p["transitions"] += len(steps)
        if steps:
            cov = [steps[0]["coverage_before"]] + [s["coverage_after"] for s in steps]
            p["start"].append(cov[0])
            p["final"].append(cov[-1])
            p["max"].append(max(cov))
            p["missed"] += sum("missed" in s["flags"] for s in steps)
        report["episodes"] += 1
        report["transitions"] += len(steps)
    for name, p in per_policy.items():
        report["policies"][name] = {
            "episodes": p["episodes"],
            "transitions": p["transitions"],
            "missed_picks": p["missed"],
            **{f"coverage_{k}": _stats(p[k]) for k in ("start", "final", "max")},
        }
    for f in sorted((out / CRASHED_DIR).glob("*.mcap.bad")):
        report["set_aside"].append(str(f.relative_to(out)))
    crashed = sorted(episodes_dir.glob(f"*{PART_SUFFIX}")) + sorted((out / CRASHED_DIR).glob(f"*{PART_SUFFIX}"))
    for f in crashed:
        try:
            salvageable = len(read_episode(f, salvage=True).steps)
        except LogError as err:
            salvageable = f"unreadable ({err})"
        where = (
            "pending (re-collected on the next run)"
            if f.parent == episodes_dir
            else "kept in crashed/ (its episode was re-collected)"
        )
        report["crashed"].append({"file": str(f.relative_to(out)), "complete_steps": salvageable, "status": where})
    return report


def _stats(values: list[float]) -> dict | None:
    if not values:
        return None
    a = np.array(values)
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max())}


def format_inspection(r: dict) -> str:
    lines = [
        f"run {r['dir']}: {r['episodes']} complete episodes, {r['transitions']} transitions"
        + (f" of {r['target_transitions']}" if r.get("target_transitions") else "")
    ]
    for name, p in sorted(r["policies"].items()):
        lines.append(
            f"  policy {name}: {p['episodes']} episodes, {p['transitions']} transitions, "
            f"{p['missed_picks']} missed picks"
        )
        for k in ("start", "final", "max"):
            s = p[f"coverage_{k}"]
            if s:
                lines.append(
                    f"    coverage {k:5s}: {s['mean']:.1%} +- {s['std']:.1%} (min {s['min']:.1%}, max {s['max']:.1%})"
                )
    if r["crashed"]:
        lines.append(f"  crashed files: {len(r['crashed'])}")
        for c in r["crashed"]:
            lines.append(f"    {c['file']}: {c['complete_steps']} complete steps salvageable; {c['status']}")
    else:
        lines.append("  crashed files: none")
    for u in r["unreadable"]:
        lines.append(f"  UNREADABLE {u} (the next run sets it aside in crashed/ and re-collects its episode)")
    for f in r.get("set_aside", []):
        lines.append(f"  set aside: {f} (it did not read; its episode was re-collected)")
    return "\n".join(lines)
