"""`python -m evaluate generalise`: flattening on seen and unseen garments (docs/generalise.md).

Each garment of a set (conf/generalise/garments.yaml: a name and its overrides) is one flattening
evaluation, `DIR/<set>/<garment>/`, of every policy from K seeded start states of the split: trial i
of every garment and policy starts from the crumple drawn by (split, seed, i), so policies are
paired within a garment. Each of them resumes as `evaluate flatten` does, and DIR/run.json refuses
a re-run with other settings. From the logs alone: results.csv (one row per trial: garment, family,
set, peak, final and AUC coverage, reached, actions to C), table.md / table.csv (policies by set
and metric, mean and 95 % bootstrap interval, then a breakdown per family) and coverage_by_set.png.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from collect.cell.config import ConfigError, SimCellConfig
from collect.paths import conf_dir
from collect.recording.files import replacing, write_atomic
from evaluate.reporting.plot import band, colours
from evaluate.reporting.results import RUN_FILE, collect_rows, load_run, write_csv
from evaluate.reporting.stats import bootstrap_interval
from evaluate.running.run import run_evaluation
from evaluate.running.settings import Settings, UsageError, differences, parse_settings

EVALUATION = "generalise"
SETS_FILE = "generalise/garments.yaml"  # under conf/
FIGURE = "coverage_by_set.png"
METRICS = (
    ("peak_coverage", "peak"),
    ("final_coverage", "final"),
    ("auc_coverage", "AUC"),
)
# (column, pyarrow-style type, what it is): docs/generalise.md lists the same.
COLUMNS = [
    ("policy", "string", "the algorithm (conf/policy/<name>.yaml)"),
    ("set", "string", "the garment set (seen, unseen, ...)"),
    ("garment", "string", "the garment's name in the sets file"),
    ("family", "string", "its family (cell.garment.family)"),
    ("trial", "int64", "trial i: it starts from the crumple of (split, seed, i)"),
    ("seed", "int64", "--seed"),
    ("split", "string", "the start states' split"),
    ("start_coverage", "float64", "coverage of o_0, fraction of this garment's flat mask"),
    ("peak_coverage", "float64", "the highest coverage of o_0..o_T"),
    ("final_coverage", "float64", "coverage of o_T"),
    ("auc_coverage", "float64", "mean coverage after each action of the budget (o_1..o_B, held at o_T after T)"),
    ("actions", "int64", "actions executed (T)"),
    ("reached", "bool", "whether an observation met the threshold"),
    ("actions_to_threshold", "int64", "actions before the first observation at the threshold (B when never)"),
    ("ended", "string", "why the trial ended"),
    ("log", "string", "the trial's episode log, relative to DIR"),
]
_NAME = re.compile(r"^[a-z0-9][a-z0-9_]*$")


def load_sets(path: Path | None = None) -> dict[str, dict[str, list[str]]]:
    """set -> garment -> overrides, from a sets file (default conf/generalise/garments.yaml); a
    malformed one is refused naming the file and the entry."""
    path = Path(path) if path is not None else conf_dir() / SETS_FILE
    if not path.is_file():
        raise UsageError(f"--sets={path}: no such file (expected a YAML file: set -> garment -> [overrides])")
    try:
        raw = OmegaConf.to_container(OmegaConf.load(path))
    except Exception as err:  # noqa: BLE001 - the YAML parser's own message names the line
        raise UsageError(f"{path}: not readable YAML ({err})") from None
    if not isinstance(raw, dict) or not raw:
        raise UsageError(f"{path}: expected a mapping of garment sets, e.g. seen: {{tshirt: []}}")
    sets: dict[str, dict[str, list[str]]] = {}
    owner: dict[str, str] = {}
    for set_name, garments in raw.items():
        if not isinstance(set_name, str) or not _NAME.match(set_name):
            raise UsageError(f"{path}: set {set_name!r}: expected a name of lower-case letters, digits and _")
        if not isinstance(garments, dict) or not garments:
            raise UsageError(f"{path}: {set_name}: expected a mapping of garment name -> [overrides]")
        sets[set_name] = {}
        for name, overrides in garments.items():
            where = f"{path}: {set_name}.{name}"
            if not isinstance(name, str) or not _NAME.match(name):
                raise UsageError(f"{where}: expected a garment name of lower-case letters, digits and _")
            if name in owner:
                raise UsageError(f"{where}: the name is also a garment of set {owner[name]!r}; names must be unique")
            if not isinstance(overrides, list) or not all(isinstance(o, str) and "=" in o for o in overrides):
                raise UsageError(f"{where}: expected a list of key=value overrides, e.g. [garment=towel]")
            owner[name] = set_name
            sets[set_name][name] = list(overrides)
    return sets


def garment_keys(cell: dict) -> tuple[tuple, tuple]:
    """A composed simulated cell's garment shape (family, sizes, mesh file) and look (garment and mat colour)."""
    cfg = SimCellConfig.from_dict(cell)
    g = cfg.garment
    shape = (g.family, tuple(sorted(g.sizes().items())), g.mesh_path)
    look = (tuple(round(c, 4) for c in g.color), tuple(round(c, 4) for c in cfg.physics.mat_color))
    return shape, look


def check_disjoint(cells: dict[tuple[str, str], dict]) -> None:
    """No garment of one set may share its shape or its look with a garment of another set."""
    keys = {k: garment_keys(c) for k, c in cells.items()}
    items = list(keys.items())
    for i, ((set_a, a), (shape_a, look_a)) in enumerate(items):
        for (set_b, b), (shape_b, look_b) in items[i + 1 :]:
            if set_a == set_b:
                continue
            for what, x, y in (
                ("shape (family and sizes)", shape_a, shape_b),
                ("look (garment and mat colour)", look_a, look_b),
            ):
                if x == y:
                    raise UsageError(
                        f"garment sets overlap: {set_a}.{a} and {set_b}.{b} have the same {what}; "
                        "sets must be disjoint by shape and by look (change one of them in the sets file)"
                    )


def trained_garments(ckpt: str) -> list[dict] | None:
    """The simulated cells a checkpoint's dataset was collected on (one per distinct logged cell),
    from the dataset's episodes.parquet; None when the dataset is not on this machine."""
    import pyarrow.parquet as pq  # at call time: keeps pyarrow out of start-up

    from collect.compose import logged_cell_config
    from train.checkpoints import load_checkpoint  # at call time: keeps torch out of start-up

    dataset = (load_checkpoint(ckpt)["foldcell"].get("dataset") or {}).get("path")
    episodes = Path(dataset) / "episodes.parquet" if dataset else None
    if episodes is None or not episodes.is_file():
        return None
    cells = set(pq.read_table(episodes, columns=["cell"]).column("cell").to_pylist())
    return [logged_cell_config(json.loads(c)) for c in sorted(cells) if c]


def check_trained_on_seen(ckpts: dict[str, str], cells: dict[tuple[str, str], dict]) -> dict[str, str]:
    """Each checkpoint's garments against the sets: a model trained on a garment that shares its shape
    or its look with a garment outside `seen` is refused. Returns what run.json records of each."""
    record = {}
    for name, ckpt in ckpts.items():
        trained = trained_garments(ckpt)
        if trained is None:
            record[name] = "unknown: its dataset is not on this machine"
            continue
        keys = [garment_keys(c) for c in trained]
        for (s, g), cell in cells.items():
            if s == "seen":
                continue
            shape, look = garment_keys(cell)
            for t_shape, t_look in keys:
                if shape == t_shape or look == t_look:
                    what = "shape" if shape == t_shape else "look"
                    raise UsageError(
                        f"ckpt.{name}={ckpt}: its dataset holds a garment with the {what} of {s}.{g}; "
                        "models are trained on the seen set only (train on seen garments, or move it to seen)"
                    )
        record[name] = f"{len(keys)} garment(s), none with the shape or look of a garment outside seen"
    return record


def generalise_settings(
    policies: str,
    sets_arg: str,
    starts: int,
    max_actions: int,
    seed: int,
    threshold_px: int | None,
    overrides: list[str],
    split: str = "test",
    allow_overlap: bool = False,
    sets_file: Path | None = None,
) -> tuple[dict, list[tuple[str, str, Settings]]]:
    """DIR/run.json's identity and one flattening evaluation's settings per (set, garment); any
    bad input is refused before anything runs."""
    sets = load_sets(sets_file)
    chosen = [s.strip() for s in sets_arg.split(",")]
    for s in chosen:
        if s not in sets:
            raise UsageError(f"--garments: {s!r} is not a set of the sets file; expected some of {', '.join(sets)}")
    if len(set(chosen)) != len(chosen):
        raise UsageError(f"--garments={sets_arg}: a set is listed twice")
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key == "garment" or key.startswith(("garment/", "cell.garment.")):
            raise UsageError(f"{o}: the garments come from the sets file; change them there (or pass --sets FILE)")
    evaluations = []
    cells = {}
    for s in sets:  # every set, chosen or not: disjointness is a property of the file
        for name, own in sets[s].items():
            try:
                settings = parse_settings(
                    policies,
                    starts,
                    max_actions,
                    seed,
                    threshold_px,
                    [*own, *overrides],
                    "flatten",
                    "",
                    split,
                    allow_overlap,
                )
            except UsageError as err:
                raise UsageError(f"{s}.{name}: {err}") from None
            if settings.cell.get("_target_", "collect.cell.sim.SimCell") != "collect.cell.sim.SimCell":
                raise UsageError(f"{s}.{name}: generalise runs on the simulated cell (its garments are built)")
            try:
                cells[(s, name)] = settings.cell
                garment_keys(settings.cell)
            except ConfigError as err:
                raise UsageError(f"{s}.{name}: {err}") from None
            if s in chosen:
                evaluations.append((s, name, settings))
    check_disjoint(cells)
    trained_on = check_trained_on_seen(evaluations[0][2].ckpts, cells) if evaluations else {}
    identity = {
        "evaluation": EVALUATION,
        "policies": [a.name for a in evaluations[0][2].algorithms],
        "sets": {s: sets[s] for s in chosen},
        "families": {f"{s}.{n}": st.cell["garment"]["family"] for s, n, st in evaluations},
        "starts": starts,
        "max_actions": max_actions,
        "seed": seed,
        "split": split,
        "threshold": evaluations[0][2].rule.to_dict(),
        # cell and primitives overrides; a policy's own (policy.*, ckpt.*) are its evaluations' to check
        "overrides": [o for o in overrides if not o.lstrip("+~").startswith(("ckpt.", "policy."))],
        "ckpt": evaluations[0][2].ckpts,
        "trained_on": trained_on,
    }
    return identity, evaluations


def run_generalise(
    identity: dict,
    evaluations: list[tuple[str, str, Settings]],
    out: Path,
    workers: int | None,
    command: list[str],
    shards: int | None = None,
    launcher: list[str] | tuple[str, ...] = (),
) -> dict:
    """Run (or resume) every garment's evaluation into DIR/<set>/<garment>/, then write DIR's outputs.
    `shards`, `launcher`: each garment's trials as that many Hydra launcher jobs (as `evaluate flatten --shards`)."""
    out = Path(out)
    path = out / RUN_FILE
    if path.is_file():
        try:
            on_disk = json.loads(path.read_text())
        except ValueError as err:
            raise UsageError(f"{path}: unreadable ({err}); choose another --out") from None
        if on_disk.get("evaluation") != EVALUATION:
            raise UsageError(f"--out={out}: holds an evaluation of another kind; choose another --out")
        # Policies may be added to a run, as to an `evaluate flatten` directory; the rest must match.
        per_policy = ("command", "commands", "policies", "ckpt", "trained_on")
        diff = differences(
            {k: v for k, v in on_disk.items() if k not in per_policy},
            {k: v for k, v in identity.items() if k not in per_policy},
        )
        if diff:
            raise UsageError(
                f"--out={out}: holds a generalisation run of other settings ({diff[0]}); choose another --out"
            )
    else:
        on_disk = {}
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out={out}: cannot create the directory ({err.strerror or err})") from None
    policies = list(on_disk.get("policies", []))
    policies += [p for p in identity["policies"] if p not in policies]
    commands = list(on_disk.get("commands", []))
    commands += [command] if command not in commands else []
    record = {
        **identity,
        "policies": policies,
        "ckpt": {**on_disk.get("ckpt", {}), **identity["ckpt"]},
        "trained_on": {**on_disk.get("trained_on", {}), **identity["trained_on"]},
        "command": command,
        "commands": commands,
    }
    write_atomic(path, json.dumps(record, indent=1, sort_keys=True))
    new = 0
    for k, (s, name, settings) in enumerate(evaluations, 1):
        print(f"[{k}/{len(evaluations)}] {s}.{name} ({settings.cell['garment']['family']})", flush=True)
        figures = run_evaluation(settings, out / s / name, workers, command, shards=shards, launcher=launcher)
        new += int(figures.get("new", 0))
    return {**write_generalise_outputs(out), "new": new}


def auc(curve: list[float], budget: int) -> float:
    """Mean coverage after each of the budget's actions (o_1..o_B), a trial that ended at T held at o_T."""
    c = list(curve)
    after = c[1 : budget + 1] + [c[-1]] * (budget - (len(c) - 1))
    return float(np.mean(after)) if budget > 0 else float(c[0])


def trial_rows(out: Path) -> tuple[dict, list[dict], dict]:
    """run.json, one row per complete trial of every garment, and set -> policy -> coverage curves."""
    out = Path(out)
    run = json.loads((out / RUN_FILE).read_text())
    budget = int(run["max_actions"])
    rows, curves = [], {s: {p: [] for p in run["policies"]} for s in run["sets"]}
    for s, garments in run["sets"].items():
        for name in garments:
            sub = out / s / name
            if not (sub / RUN_FILE).is_file():
                continue
            got = collect_rows(sub, load_run(sub))
            by_policy = {p: iter(got.curves.get(p, [])) for p in run["policies"]}
            for r in got.rows:
                curve = next(by_policy[r["algorithm"]])
                rows.append(
                    {
                        "policy": r["algorithm"],
                        "set": s,
                        "garment": name,
                        "family": run["families"][f"{s}.{name}"],
                        "trial": r["trial"],
                        "seed": r["seed"],
                        "split": r["split"],
                        "start_coverage": r["start_coverage"],
                        "peak_coverage": r["max_coverage"],
                        "final_coverage": r["final_coverage"],
                        "auc_coverage": auc(curve, budget),
                        "actions": r["actions"],
                        "reached": r["reached"],
                        "actions_to_threshold": r["actions_to_threshold"],
                        "ended": r["ended"],
                        "log": f"{s}/{name}/{r['log']}",
                    }
                )
                curves[s][r["algorithm"]].append(curve)
    return run, rows, curves


def _cell(values: list[float]) -> str:
    if not values:
        return "—"
    lo, hi = bootstrap_interval(values)
    return f"{100 * np.mean(values):.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _reached(rows: list[dict]) -> str:
    return f"{sum(1 for r in rows if r['reached'] in (True, 'true'))}/{len(rows)}"


def tables(run: dict, rows: list[dict]) -> tuple[str, list[dict]]:
    """table.md's text and table.csv's rows: per policy and set, each metric's mean and interval."""
    sets = list(run["sets"])
    csv_rows = []
    head = ["policy"] + [f"{s} {label}" for s in sets for _, label in METRICS] + [f"{s} reached C" for s in sets]
    md = [
        f"# Generalisation: {', '.join(run['policies'])} on {', '.join(sets)} garments",
        "",
        f"{run['starts']} start states per garment from the {run['split']} split (seed {run['seed']}), "
        f"at most {run['max_actions']} actions, coverage as % of each garment's own flat mask: mean "
        "[95 % bootstrap interval over the set's trials]. AUC: mean coverage after each action of the budget.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for p in run["policies"]:
        cells = [p]
        for s in sets:
            mine = [r for r in rows if r["policy"] == p and r["set"] == s]
            for key, _ in METRICS:
                values = [float(r[key]) for r in mine]
                cells.append(_cell(values))
                lo, hi = bootstrap_interval(values) if values else (None, None)
                csv_rows.append(
                    {
                        "policy": p,
                        "set": s,
                        "family": "",
                        "metric": key,
                        "trials": len(values),
                        "mean": float(np.mean(values)) if values else None,
                        "ci_low": lo,
                        "ci_high": hi,
                    }
                )
        cells += [_reached([r for r in rows if r["policy"] == p and r["set"] == s]) for s in sets]
        md.append("| " + " | ".join(cells) + " |")
    md += [
        "",
        "## By family",
        "",
        "| policy | set | family | garments | trials | final | AUC | reached C |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in run["policies"]:
        for s in sets:
            families = sorted({r["family"] for r in rows if r["policy"] == p and r["set"] == s})
            for f in families:
                mine = [r for r in rows if r["policy"] == p and r["set"] == s and r["family"] == f]
                garments = sorted({r["garment"] for r in mine})
                final = [float(r["final_coverage"]) for r in mine]
                area = [float(r["auc_coverage"]) for r in mine]
                cells = [p, s, f, ", ".join(garments), str(len(mine)), _cell(final), _cell(area), _reached(mine)]
                md.append("| " + " | ".join(cells) + " |")
                for key, values in (("final_coverage", final), ("auc_coverage", area)):
                    lo, hi = bootstrap_interval(values)
                    csv_rows.append(
                        {
                            "policy": p,
                            "set": s,
                            "family": f,
                            "metric": key,
                            "trials": len(values),
                            "mean": float(np.mean(values)),
                            "ci_low": lo,
                            "ci_high": hi,
                        }
                    )
    expected = sum(len(g) for g in run["sets"].values()) * run["starts"] * len(run["policies"])
    if len(rows) < expected:
        md += ["", f"{len(rows)} of {expected} trials are complete: re-run the command to finish the rest."]
    return "\n".join(md) + "\n", csv_rows


TABLE_COLUMNS = [
    ("policy", "string", ""),
    ("set", "string", ""),
    ("family", "string", "empty: the whole set"),
    ("metric", "string", ""),
    ("trials", "int64", ""),
    ("mean", "float64", ""),
    ("ci_low", "float64", "95 % bootstrap"),
    ("ci_high", "float64", "95 % bootstrap"),
]


def plot_sets(out: Path, run: dict, curves: dict) -> str | None:
    """coverage_by_set.png: mean coverage (± one sd) against actions, one panel per set."""
    import matplotlib  # at call time: keeps matplotlib out of start-up

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # at call time: keeps matplotlib out of start-up

    sets = [s for s in run["sets"] if any(curves[s].values())]
    if not sets:
        return None
    length = int(run["max_actions"])
    fig, axes = plt.subplots(1, len(sets), figsize=(6 * len(sets), 4.4), dpi=100, sharey=True, squeeze=False)
    x = np.arange(length + 1)
    for ax, s in zip(axes[0], sets):
        for p, c in zip(run["policies"], colours(len(run["policies"]))):
            if not curves[s][p]:
                continue
            m, sd = band(curves[s][p], length)
            ax.plot(x, 100 * m, color=c, lw=1.8, label=f"{p} ({len(curves[s][p])} trials)")
            ax.fill_between(x, 100 * (m - sd), 100 * (m + sd), color=c, alpha=0.2, lw=0)
        if run["threshold"]["rule"] == "fraction":
            ax.axhline(100 * float(run["threshold"]["value"]), ls="--", color="k", lw=1)
        ax.set(title=f"{s} garments ({len(run['sets'][s])})", xlabel="actions", xlim=(0, length), ylim=(0, 110))
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=9)
    axes[0][0].set_ylabel("coverage (% of the garment's flat mask)")
    fig.tight_layout()
    with replacing(out / FIGURE) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": f"matplotlib {matplotlib.__version__}"})
    plt.close(fig)
    return FIGURE


def write_generalise_outputs(out: Path) -> dict:
    """DIR/results.csv, table.md, table.csv and coverage_by_set.png from the garments' logs."""
    out = Path(out)
    run, rows, curves = trial_rows(out)
    write_csv(out / "results.csv", rows, COLUMNS)
    table, csv_rows = tables(run, rows)
    write_atomic(out / "table.md", table)
    write_csv(out / "table.csv", csv_rows, TABLE_COLUMNS)
    plot = plot_sets(out, run, curves)
    return {"table": table, "rows": len(rows), "plot": plot or "none", "out": out}


def is_generalise_dir(path: Path) -> bool:
    p = Path(path) / RUN_FILE
    try:
        run = json.loads(p.read_text()) if p.is_file() else None
    except (OSError, ValueError):
        return False  # not readable as a generalisation run: `report` names what is wrong with it
    return isinstance(run, dict) and run.get("evaluation") == EVALUATION
