"""`python -m evaluate calibrate`: the simulated cloth measured against the paper's baseline rows.

For each candidate cell configuration (a named list of `cell.*` / `primitives.*` overrides,
`conf/calibration/*.yaml`), the calibration rows — and only those (crumple, RAND, AEP, and the
ORACLE standing in for HUMAN; the learned rows and the ablations are held out) — are measured:

- crumple statistics over `--crumples` seeded crumples: coverage mean and sd, how many show cloth
  through cloth (`SimCell.self_intersections`), wall seconds per crumple;
- `evaluate flatten --policies rand,aep,oracle` with the paper's protocol (paired trials, at most
  `--max-actions`, stop at C), into `DIR/<config>/`. The ORACLE, HUMAN's stand-in, asks whether a
  good policy can still flatten the cloth, so it plays its best: with `lookahead` (its 4 best pulls
  tried on the simulator and undone), the same for every configuration.

A grid of Hydra overrides after the options (`cell.tool.grasp_strength=0.46,0.475
primitives.drop_height=0.3,0.55`, Hydra's sweep syntax; `cell.*` and `primitives.*` only) is laid
over each named configuration: every point of it is a candidate of its own, named
`<config>+<key>=<value>...`. `--crumples-only` measures the crumple statistics alone (the first,
cheap cut of a lever, before its flattening rows).

Each figure is scored against its target band (TARGETS: the paper's real-cell numbers and the
issue's bands); `DIR/calibration.md` holds the table (configurations x figures, ours beside the
paper's, each marked in or out of its band), the configuration with the most figures in band, and
`DIR/crumples.png` the first crumples of each configuration side by side. `--against REF` (a
candidate's directory from an earlier run, `DIR/<config>`) adds each candidate's paired differences
from it: crumple i against its crumple i, trial i against its trial i (the same seeds). Resumable:
finished crumple statistics (`DIR/<config>/crumples.json`, with the configuration and split they were measured on:
another configuration's or split's are refused, never reused) and finished trials are kept.

Crumples and trials are drawn from the `val` split (collect.recording.splits): the cloth is tuned on them, so
no reported table (`test`) and no training run (`train`) starts from any of them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
from omegaconf import OmegaConf

from collect.cell.config import ConfigError, PrimitiveConfig, SimCellConfig
from collect.compose import compose, make_cell
from collect.paths import conf_dir
from collect.recording.files import write_atomic
from collect.recording.splits import UNRECORDED, SplitError, check_split, start_rng
from collect.recording.workers import worker_pool
from evaluate.reporting.results import read_csv
from evaluate.reporting.summary import msd, pm
from evaluate.running.run import run_evaluation
from evaluate.running.settings import MAX_ACTIONS, MAX_TRIALS, UsageError, differences, parse_settings

CRUMPLES_FILE = "crumples.json"
NAME_BYTES_MAX = 255  # a candidate's name is its directory's: the longest name most filesystems take
ORACLE_OVERRIDES = ["policy.lookahead=4"]  # scoped by `evaluate flatten` to the policies that have the key: the ORACLE

# (figure, low, high, the paper's value as printed): the calibrated default must fall in each band.
TARGETS = [
    ("crumple_mean", 0.33, 0.42, "37.5"),
    ("crumple_sd", 0.10, None, "14.9"),
    ("rand_max", 0.48, 0.62, "55.0 ± 6.0"),
    ("aep_max", 0.48, 0.65, "55.3 ± 5.5"),
    ("aep_reached_rate", None, 0.1, "0 of 10"),
    ("oracle_reached_rate", 0.9, None, "HUMAN: 10 of 10"),
    ("oracle_actions", None, 15.0, "HUMAN: 11.9 ± 5.3"),
    ("clean_crumples", None, None, ">= 29 of 30 without cloth through cloth"),
]


def load_configs(names: list[str] | None) -> dict[str, list[str]]:
    """Named candidate configurations from conf/calibration/*.yaml (`configs: {name: [overrides]}`)."""
    configs: dict[str, list[str]] = {}
    for f in sorted((conf_dir() / "calibration").glob("*.yaml")):
        for name, overrides in (OmegaConf.to_container(OmegaConf.load(f)).get("configs") or {}).items():
            configs[str(name)] = [str(o) for o in (overrides or [])]
    if names:
        unknown = [n for n in names if n not in configs]
        if unknown:
            raise UsageError(
                f"--configs: {', '.join(unknown)} not in conf/calibration/*.yaml; expected some of {', '.join(configs)}"
            )
        configs = {n: configs[n] for n in names}
    return configs


def expand_grid(configs: dict[str, list[str]], grid: list[str]) -> dict[str, list[str]]:
    """Each configuration crossed with every point of `grid` (Hydra overrides, `key=a,b` sweeps)."""
    if not grid:
        return configs
    from hydra.core.override_parser.overrides_parser import OverridesParser  # at call time: keeps hydra out of start-up

    axes = []
    for text in grid:
        try:
            (o,) = OverridesParser.create().parse_overrides([text])
        except Exception as err:  # noqa: BLE001 - Hydra's parse error names the override
            raise UsageError(f"calibrate: {text}: {str(err).strip().splitlines()[0]}") from None
        key = o.get_key_element()
        if key.split(".")[0] not in ("cell", "primitives") or o.is_hydra_override():
            raise UsageError(
                f"calibrate: {text}: expected a cell.* or primitives.* override (a candidate is a cell configuration)"
            )
        values = list(o.sweep_string_iterator()) if o.is_sweep_override() else [text.split("=", 1)[1]]
        axes.append([f"{key}={v}" for v in values])
    points = [[]]
    for axis in axes:
        points = [p + [o] for p in points for o in axis]
    return {"+".join([name, *point]): [*overrides, *point] for name, overrides in configs.items() for point in points}


def _cell_config(overrides: list[str]) -> tuple[dict, dict]:
    """The composed cell and primitives of a candidate, checked here (a value out of range fails by
    name now, not in a crumple worker)."""

    try:
        cfg = compose(list(overrides))
    except Exception as err:  # noqa: BLE001 - Hydra names the bad override
        raise UsageError(f"overrides {' '.join(overrides)}: {str(err).splitlines()[0]}") from None
    cell, primitives = (
        OmegaConf.to_container(cfg.cell, resolve=True),
        OmegaConf.to_container(cfg.primitives, resolve=True),
    )
    try:
        SimCellConfig.from_dict(cell)
        PrimitiveConfig(**primitives)
    except (ConfigError, TypeError) as err:
        raise UsageError(f"overrides {' '.join(overrides)}: {err}") from None
    return cell, primitives


def _crumple(cell_cfg: dict, primitives: dict, split: str, seed: int, i: int) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")

    global _cached
    key = json.dumps([cell_cfg, primitives], sort_keys=True)
    if _cached.get("key") != key:
        if _cached.get("cell") is not None:
            _cached["cell"].close()
        _cached = {"key": key, "cell": make_cell(cell_cfg)}
    cell = _cached["cell"]
    t = time.perf_counter()
    cell.reset("crumpled", start_rng(split, seed, i), primitives)
    seconds = time.perf_counter() - t
    obs = cell.observe()
    small = cv2.resize(obs.rgb, (obs.rgb.shape[1] // 4, obs.rgb.shape[0] // 4), interpolation=cv2.INTER_AREA)
    return {
        "i": i,
        "coverage": obs.coverage,
        "self_intersections": cell.self_intersections(),
        "seconds": seconds,
        "image": cv2.imencode(".png", small[..., ::-1])[1].tobytes().hex() if i < 4 else None,
    }


_cached: dict = {}


def _finished_crumples(out: Path, config: dict, split: str) -> dict | None:
    """The crumple statistics already in `out`, if any; refused when measured on another configuration
    or from another split's start states."""
    path = out / CRUMPLES_FILE
    if not path.is_file():
        return None
    done = json.loads(path.read_text())
    if done.get("split", UNRECORDED) != split:
        raise UsageError(
            f"{path}: crumples of the {done.get('split', UNRECORDED)!r} split, this run draws from {split!r}; "
            "choose another --out, or remove that directory to measure these crumples"
        )
    if "config" in done and done["config"] != config:  # files from before it was recorded resume as they did
        raise UsageError(
            f"{path}: crumples of another configuration ({'; '.join(differences(done['config'], config)[:6])}); "
            "choose another --out, or remove that directory to measure this configuration"
        )
    return done


def crumple_stats(
    out: Path, cell_cfg: dict, primitives: dict, n: int, seed: int, workers: int, split: str = "val"
) -> dict:
    path = out / CRUMPLES_FILE
    config = {"cell": cell_cfg, "primitives": primitives}
    done = _finished_crumples(out, config, split)
    if done is not None and done.get("n") == n and done.get("seed") == seed:
        return done
    with worker_pool(max(1, min(workers, n))) as pool:
        rows = list(pool.map(_crumple, [cell_cfg] * n, [primitives] * n, [split] * n, [seed] * n, range(n)))
    cov = np.array([r["coverage"] for r in rows])
    result = {
        "n": n,
        "seed": seed,
        "split": split,
        "config": config,
        "crumple_mean": float(cov.mean()),
        "crumple_sd": float(cov.std()),
        "clean_crumples": int(sum(r["self_intersections"] == 0 for r in rows)),
        "seconds_per_crumple": float(np.median([r["seconds"] for r in rows])),
        "coverage": cov.tolist(),
        "images": [r["image"] for r in rows if r["image"]],
    }
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(result))
    return result


def flatten_rows(
    out: Path, overrides: list[str], trials: int, max_actions: int, seed: int, workers: int, split: str = "val"
) -> tuple[dict, list[dict]]:
    """The flattening figures of a candidate, and its trials (results.csv's rows)."""

    settings = parse_settings(
        "rand,aep,oracle", trials, max_actions, seed, None, [*overrides, *ORACLE_OVERRIDES], split=split
    )
    run_evaluation(settings, out, workers, ["python", "-m", "evaluate", "calibrate"])
    rows = read_csv(out / "results.csv")
    fig = {}
    for alg in ("rand", "aep", "oracle"):
        mine = [r for r in rows if r["algorithm"] == alg]
        fig[f"{alg}_max"] = float(np.mean([float(r["max_coverage"]) for r in mine]))
        fig[f"{alg}_max_sd"] = float(np.std([float(r["max_coverage"]) for r in mine]))
        fig[f"{alg}_reached"] = int(sum(r["reached"] == "true" for r in mine))
        fig[f"{alg}_reached_rate"] = fig[f"{alg}_reached"] / max(1, len(mine))
        reached = [int(r["actions_to_threshold"]) for r in mine if r["reached"] == "true"]
        fig[f"{alg}_actions"] = float(np.mean(reached)) if reached else None
        walls = [float(r["wall_seconds"]) / int(r["actions"]) for r in mine if r["wall_seconds"] and int(r["actions"])]
        fig[f"{alg}_wall_per_action"] = float(np.median(walls)) if walls else None
    fig["trials"] = trials
    return fig, rows


# (figure, what is compared, scale): the paired differences `--against` reports.
PAIRED = [
    ("crumple coverage (points)", None, 100),
    ("RAND max coverage (points)", ("rand", "max_coverage"), 100),
    ("AEP max coverage (points)", ("aep", "max_coverage"), 100),
    ("ORACLE actions", ("oracle", "actions"), 1),
]


def load_reference(path: Path, seed: int, max_actions: int, split: str = "val") -> dict:
    """An earlier run's candidate directory to pair against: its crumple coverages and its
    flattening trials, refused unless they were made with this run's split, seed and action limit."""

    path = Path(path)
    crumples, results = path / CRUMPLES_FILE, path / "flatten" / "results.csv"
    if not crumples.is_file() and not results.is_file():
        raise UsageError(
            f"--against {path}: no {CRUMPLES_FILE} or flatten/results.csv there; expected a candidate's "
            "directory of an earlier `evaluate calibrate` run (its DIR/<config>)"
        )
    ref = {"path": str(path), "coverage": None, "rows": []}
    if crumples.is_file():
        done = json.loads(crumples.read_text())
        if done.get("seed") != seed:
            raise UsageError(
                f"--against {crumples}: crumpled with seed {done.get('seed')}; this run's --seed is {seed} "
                "(paired trials need the same seeds)"
            )
        if done.get("split", UNRECORDED) != split:
            raise UsageError(
                f"--against {crumples}: crumples of the {done.get('split', UNRECORDED)!r} split; "
                f"this run draws from {split!r} "
                "(paired trials need the same starts)"
            )
        ref["coverage"] = done["coverage"]
    if results.is_file():
        run = json.loads((results.parent / "run.json").read_text()) if (results.parent / "run.json").is_file() else {}
        if run.get("seed", seed) != seed or run.get("max_actions", max_actions) != max_actions:
            raise UsageError(
                f"--against {results.parent}: run with seed {run.get('seed')} "
                f"and at most {run.get('max_actions')} actions; "
                f"this run has --seed {seed} and --max-actions {max_actions} (paired trials need the same protocol)"
            )
        ref_split = run.get("protocol", {}).get("split", UNRECORDED)
        if ref_split != split:
            raise UsageError(
                f"--against {results.parent}: trials of the {ref_split!r} split; this run draws from {split!r} "
                "(paired trials need the same starts)"
            )
        ref["rows"] = read_csv(results)
    return ref


def paired_differences(fig: dict, rows: list[dict], ref: dict) -> dict[str, tuple]:
    """Mean, sd and count of candidate - reference over what both measured, for each PAIRED figure."""

    out = {}
    for label, what, scale in PAIRED:
        if what is None:
            a, b = fig.get("coverage") or [], ref["coverage"] or []
            out[label] = msd([x - y for x, y in zip(a, b)], scale)
            continue
        alg, key = what
        mine = {r["trial"]: float(r[key]) for r in rows if r["algorithm"] == alg}
        theirs = {r["trial"]: float(r[key]) for r in ref["rows"] if r["algorithm"] == alg}
        out[label] = msd([mine[t] - theirs[t] for t in sorted(set(mine) & set(theirs), key=int)], scale)
    return out


def in_band(figure: str, value, low, high, crumples: int) -> bool | None:
    if value is None:
        return None
    if figure == "clean_crumples":
        return value >= crumples - max(1, crumples // 30)
    return (low is None or value >= low) and (high is None or value <= high)


def score(fig: dict, crumples: int) -> tuple[int, int]:
    marks = [in_band(f, fig.get(f), lo, hi, crumples) for f, lo, hi, _ in TARGETS]
    return sum(m is True for m in marks), sum(m is not None for m in marks)


def _fmt(figure: str, v) -> str:
    if v is None:
        return "—"
    if figure.endswith(("_mean", "_sd", "_max", "_rate")):
        return f"{100 * v:.1f} %"
    return f"{v:.1f}" if isinstance(v, float) else str(v)


def report(
    out: Path, results: dict[str, dict], configs: dict[str, list[str]], crumples: int, reference: dict | None = None
) -> str:
    names = list(results)
    best = max(names, key=lambda n: score(results[n], crumples)[0]) if names else None
    L = [
        "# Calibration of the simulated cell against the paper's baseline rows",
        "",
        "Only the baseline rows are used (crumple, RAND, AEP, ORACLE for HUMAN); "
        "the learned rows and ablations are held out.",
        "",
        "| figure | target | paper | " + " | ".join(f"`{n}`" for n in names) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in names) + " |",
    ]
    for f, lo, hi, paper in TARGETS:
        band = (
            ("≥ " + _fmt(f, lo))
            if hi is None and lo is not None
            else ("≤ " + _fmt(f, hi))
            if lo is None and hi is not None
            else f"{_fmt(f, lo)}–{_fmt(f, hi)}"
            if lo is not None
            else f"≥ {crumples - max(1, crumples // 30)} of {crumples}"
        )
        cells = []
        for n in names:
            v = results[n].get(f)
            ok = in_band(f, v, lo, hi, crumples)
            cells.append(_fmt(f, v) + ("" if ok is None else " ✓" if ok else " ✗"))
        L.append(f"| {f} | {band} | {paper} | " + " | ".join(cells) + " |")
    for f in ("seconds_per_crumple", "rand_wall_per_action", "aep_wall_per_action", "oracle_wall_per_action"):
        L.append(f"| {f} (s) | | | " + " | ".join(_fmt(f, results[n].get(f)) for n in names) + " |")
    L += ["", "Configurations:", *[f"- `{n}`: {' '.join(configs[n]) or '(the default cell)'}" for n in names], ""]
    if best:
        hit, of = score(results[best], crumples)
        L.append(f"Most figures in band: `{best}` ({hit} of {of}{'' if of == len(TARGETS) else ' measured'}).")
    if reference is not None:
        L += [
            "",
            f"Paired against `{reference['path']}` (candidate minus reference, mean ± sd over the crumples and trials "
            "both have; the same seeds, so crumple i and trial i start from the same seeded procedure):",
            "",
            "| difference | " + " | ".join(f"`{n}`" for n in names) + " |",
            "| --- | " + " | ".join("---" for _ in names) + " |",
        ]
        diffs = {n: results[n]["paired"] for n in names}
        for label, _, _ in PAIRED:
            L.append(f"| {label} | " + " | ".join(pm(diffs[n][label], sign=True, pairs=True) for n in names) + " |")
    _montage(out / "crumples.png", results)
    return "\n".join(L) + "\n"


def _montage(path: Path, results: dict[str, dict]) -> None:
    rows = []
    for name, r in results.items():
        imgs = [cv2.imdecode(np.frombuffer(bytes.fromhex(h), np.uint8), cv2.IMREAD_COLOR) for h in r.get("images", [])]
        if not imgs:
            continue
        row = np.concatenate(imgs, axis=1)
        label = np.full((22, row.shape[1], 3), 255, np.uint8)
        cv2.putText(label, name, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, row], axis=0))
    if rows:
        width = max(r.shape[1] for r in rows)
        rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
        cv2.imwrite(str(path), np.concatenate(rows, axis=0))


def calibrate(
    out: Path,
    names: list[str] | None,
    crumples: int,
    trials: int,
    max_actions: int,
    seed: int,
    workers: int,
    grid: list[str] | None = None,
    crumples_only: bool = False,
    against: Path | None = None,
    split: str = "val",
) -> dict:
    if crumples <= 0 or trials <= 0 or max_actions <= 0:
        raise UsageError(
            f"--crumples={crumples}, --trials={trials}, --max-actions={max_actions}: expected positive numbers"
        )
    for flag, value, most in (
        ("--crumples", crumples, MAX_TRIALS),
        ("--trials", trials, MAX_TRIALS),
        ("--max-actions", max_actions, MAX_ACTIONS),
    ):
        if value > most:
            raise UsageError(f"{flag}={value}: expected at most {most:,}")
    if seed < 0:
        raise UsageError(f"--seed={seed}: expected a non-negative integer (crumple i is seeded from (split, seed, i))")
    try:
        check_split(split)
    except SplitError as err:
        raise UsageError(str(err)) from None
    reference = load_reference(against, seed, max_actions, split) if against is not None else None
    configs = expand_grid(load_configs(names), list(grid or []))
    if not configs:
        raise UsageError("no calibration configurations (conf/calibration/*.yaml)")
    for name in configs:
        if len(name.encode()) > NAME_BYTES_MAX:
            raise UsageError(
                f"calibrate: candidate {name[:80]}... is {len(name.encode())} bytes, longer than its directory's name "
                f"may be ({NAME_BYTES_MAX}): name the fixed overrides as a configuration in conf/calibration/*.yaml "
                "and sweep only what varies after the options"
            )
    cells = {name: _cell_config(overrides) for name, overrides in configs.items()}  # every bad override before any run
    out = Path(out)
    for name, (cell_cfg, primitives) in cells.items():  # and every stale directory
        _finished_crumples(out / name, {"cell": cell_cfg, "primitives": primitives}, split)
    results = {}
    for name, overrides in configs.items():
        cell_cfg, primitives = cells[name]
        print(f"{name}: {' '.join(overrides) or '(default)'}", flush=True)
        fig = dict(crumple_stats(out / name, cell_cfg, primitives, crumples, seed, workers, split))
        rows = []
        if not crumples_only:
            flat, rows = flatten_rows(out / name / "flatten", overrides, trials, max_actions, seed, workers, split)
            fig.update(flat)
        if reference is not None:
            fig["paired"] = paired_differences(fig, rows, reference)
        results[name] = fig
        write_atomic(out / "calibration.md", report(out, results, configs, crumples, reference))
    write_atomic(
        out / "calibration.json",
        json.dumps({n: {k: v for k, v in r.items() if k != "images"} for n, r in results.items()}, indent=1),
    )
    return {"out": out, "table": (out / "calibration.md").read_text(), "results": results}
