"""`python -m evaluate sweep MULTIRUN_DIR --policy lp0ap1`: every checkpoint of a training sweep.

`python -m train -m optimizer.lr=1e-3,1e-4 ...` writes one job directory per combination,
`MULTIRUN_DIR/<job>/` with `checkpoints/best.ckpt`, `config.yaml`, `metrics.json` and Hydra's
`.hydra/overrides.yaml`. Each job with a checkpoint becomes a variant of the policy (`<policy>-<job>`,
its own log directory), all run with the flattening protocol from the same seeded crumples (paired
trials). table.md has one row per job: the overrides that differ between the jobs (from
`.hydra/overrides.yaml`; without it, the config.yaml values that differ), the job's training
figures, and its flattening figures; the best job is named (most trials reaching C, then fewest
actions, then the highest coverage). A job without a checkpoint (failed, or still running) is
skipped with a note.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import yaml

from collect.compose import policy_names
from collect.recording.splits import UNRECORDED, stream_text
from evaluate.reporting import paper_numbers
from evaluate.reporting.summary import OUTPUTS_NOTE, mean_sd, paper_pm
from evaluate.running.protocol import StopRule
from evaluate.running.settings import (
    Settings,
    UsageError,
    Variant,
    checkpoint_mark,
    parse_settings,
)

CKPT = Path("checkpoints") / "best.ckpt"
TRAIN_FIGURES = ("best_val_loss", "best_val_pixel_error_mean", "val_loss")


def _job_key(name: str):
    return (0, int(name), "") if name.isdigit() else (1, 0, name)


def _leaves(d, prefix: str = "") -> dict:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_leaves(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): d}


def find_jobs(multirun: Path) -> list[dict]:
    """The job directories of a Hydra multirun directory, in job order: {"job", "dir", "ckpt"
    (None if it has none), "overrides" (the job's command-line overrides), "metrics"}."""

    multirun = Path(multirun)
    jobs = []
    for d in sorted(
        (p for p in multirun.iterdir() if p.is_dir() and not p.name.startswith(".")), key=lambda p: _job_key(p.name)
    ):
        marks = [d / CKPT, d / "config.yaml", d / "metrics.json", d / ".hydra" / "overrides.yaml"]
        if not any(m.exists() for m in marks):
            continue  # not a job directory
        overrides, config, metrics = None, None, {}
        try:
            overrides = [str(o) for o in yaml.safe_load((d / ".hydra" / "overrides.yaml").read_text()) or []]
        except (OSError, yaml.YAMLError, TypeError):
            pass
        try:
            config = yaml.safe_load((d / "config.yaml").read_text())
        except (OSError, yaml.YAMLError):
            pass
        try:
            metrics = json.loads((d / "metrics.json").read_text())
        except (OSError, ValueError):
            pass
        jobs.append(
            {
                "job": d.name,
                "dir": d,
                "ckpt": (d / CKPT) if (d / CKPT).is_file() else None,
                "overrides": overrides,
                "config": config,
                "metrics": metrics,
            }
        )
    return jobs


def swept(jobs: list[dict]) -> dict[str, list[str]]:
    """job -> its overrides that differ between the jobs (all of them if none differ); from the
    config's differing values for jobs without .hydra/overrides.yaml."""
    if all(j["overrides"] is not None for j in jobs):
        lists = {j["job"]: j["overrides"] for j in jobs}
    else:
        leaves = {j["job"]: _leaves(j["config"] or {}) for j in jobs}
        keys = sorted({k for v in leaves.values() for k in v})
        lists = {job: [f"{k}={v[k]}" for k in keys if k in v] for job, v in leaves.items()}
    common = set.intersection(*(set(v) for v in lists.values())) if lists else set()
    varying = {job: [o for o in v if o not in common] for job, v in lists.items()}
    return varying if any(varying.values()) else lists


def sweep_settings(
    multirun: Path,
    policy: str,
    trials: int,
    max_actions: int,
    seed: int,
    threshold_px: int | None,
    overrides: list[str],
    split: str = "test",
    allow_overlap: bool = False,
) -> Settings:
    """The evaluation of every checkpoint of the sweep in `multirun`; UsageError naming a bad value."""

    multirun = Path(multirun)
    if not multirun.is_dir():
        raise UsageError(
            f"{multirun}: {'not a directory' if multirun.exists() else 'no such directory'}; "
            "expected a Hydra multirun directory (python -m train -m ... writes multirun/train/<time>)"
        )
    if policy not in policy_names():
        raise UsageError(
            f"--policy={policy!r}: not a policy; "
            "expected the learned policy the sweep trained a model for (e.g. lp0ap1)"
        )
    given = [o for o in overrides if o.startswith("ckpt.")]
    if given:
        raise UsageError(
            f"{given[0]}: a sweep's checkpoints are its jobs' ({multirun}/<job>/{CKPT.as_posix()}); leave ckpt.* out"
        )
    jobs = find_jobs(multirun)
    with_ckpt = [j for j in jobs if j["ckpt"] is not None]
    if not with_ckpt:
        raise UsageError(
            f"{multirun}: no job with {CKPT.as_posix()} "
            f"(expected MULTIRUN_DIR/<job>/{CKPT.as_posix()} of python -m train -m ...)"
        )
    for j in jobs:
        if j["ckpt"] is None:
            print(
                f"note: {multirun}/{j['job']}: no {CKPT.as_posix()} (failed, or still training?): skipped",
                file=sys.stderr,
            )
    shown = swept(with_ckpt)
    variants = [
        Variant(
            f"{policy}-{j['job']}",
            policy,
            (),
            ckpt=str(j["ckpt"].resolve()),
            info={
                "job": j["job"],
                "job_dir": str(j["dir"].resolve()),
                "job_overrides": j["overrides"],
                "swept": shown[j["job"]],
                "train_metrics": {k: j["metrics"][k] for k in TRAIN_FIGURES if k in j["metrics"]},
            },
        )
        for j in with_ckpt
    ]
    settings = parse_settings(
        variants, trials, max_actions, seed, threshold_px, overrides, "flatten", "sweep", split, allow_overlap
    )
    settings.label = f"{policy}-{multirun.name}"
    settings.extra = {"sweep": {"dir": str(multirun.resolve()), "policy": policy}}
    return settings


# ---- the table -------------------------------------------------------------------------------


def _mean(values) -> float:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else float("nan")


def best_job(run: dict, rows: list[dict]) -> str | None:
    """The variant with the most trials reaching C, then the fewest actions, then the highest coverage."""
    scored = []
    for name in run["policies"]:
        mine = [r for r in rows if r["algorithm"] == name]
        if mine:
            scored.append(
                (
                    -sum(r["reached"] for r in mine) / len(mine),
                    _mean(r["actions"] for r in mine),
                    -_mean(r["max_coverage"] for r in mine),
                    name,
                )
            )
    return min(scored)[3] if scored else None


def format_sweep_table(run: dict, rows: list[dict]) -> str:
    proto = run["protocol"]
    rule = StopRule.from_dict(proto["threshold"])
    trials = int(proto["trials"])
    info = run.get("sweep", {})
    policy = info.get("policy", "?")
    L = [
        f"# Training sweep: `{policy}` checkpoints",
        "",
        f"Sweep: {info.get('dir', '?')}. Each job's checkpoints/best.ckpt on the MuJoCo simulated cell, "
        f"{trials} trials per job "
        f"from the same seeded crumples (trial i: {stream_text(proto.get('split', UNRECORDED), proto['seed'])}), "
        f"at most {proto['max_actions']} actions, "
        f"stopping at {rule.describe()}.",
        "",
        "| Job | Overrides | Train best val_loss | Trials | % Coverage (max) | Actions | Reached C "
        "| Actions to C (reached) "
        "| Time/Act (s, sim) | Wall/Act (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in run["policies"]:
        v = run["algorithms"][name].get("variant") or {}
        mine = [r for r in rows if r["algorithm"] == name]
        acted = [r for r in mine if r["actions"] > 0]
        walls = [r for r in acted if r["wall_seconds"] is not None]
        loss = (v.get("train_metrics") or {}).get("best_val_loss")
        L.append(
            "| "
            + " | ".join(
                [
                    f"{v.get('job', '?')} (`{name}`)" + checkpoint_mark(run["algorithms"][name]),
                    " ".join(v.get("swept") or []) or "—",
                    "—" if loss is None else f"{float(loss):.4g}",
                    f"{len(mine)}/{trials}",
                    mean_sd([r["max_coverage"] for r in mine], 100),
                    mean_sd([r["actions"] for r in mine]),
                    f"{sum(r['reached'] for r in mine)}/{len(mine)}" if mine else "—",
                    mean_sd([r["actions_to_threshold"] for r in mine if r["reached"]]),
                    mean_sd([r["sim_seconds"] / r["actions"] for r in acted]),
                    mean_sd([r["wall_seconds"] / r["actions"] for r in walls], digits=2),
                ]
            )
            + " |"
        )
    row_name, p = paper_numbers.row_for(policy)
    if p is not None:
        L += [
            "",
            f"The paper's {row_name} (real cell, 10 trials): % Coverage {paper_pm(p.coverage)}, "
            f"Actions {paper_pm(p.actions)}.",
        ]
    best = best_job(run, rows)
    if best is not None:
        v = run["algorithms"][best].get("variant") or {}
        mine = [r for r in rows if r["algorithm"] == best]
        L += [
            "",
            f"Best: job {v.get('job')} (`{best}`{', ' + ' '.join(v['swept']) if v.get('swept') else ''}): "
            f"{sum(r['reached'] for r in mine)}/{len(mine)} trials reached C, "
            f"{_mean(r['actions'] for r in mine):.1f} actions on average; "
            f"checkpoint {run['algorithms'][best]['policy'].get('ckpt')}.",
        ]
    L += [
        "",
        "Mean ± standard deviation (population) over the trials; ranking: most trials reaching C, then fewest actions, "
        f"then the highest coverage. {OUTPUTS_NOTE}",
    ]
    return "\n".join(L) + "\n"
