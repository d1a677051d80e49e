"""Composing configs: Hydra composition of conf/ (the composition root), the policy registry
(conf/policy/*.yaml and their classes' Params), and building a cell from its config
(`make_cell`, `logged_cell_config` for a cell read back from a log). The typed configs themselves
are collect.cell.config's."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from collect.cell import Cell
from collect.cell.config import ConfigError, PrimitiveConfig, SimCellConfig, defaults_of
from collect.paths import conf_dir
from collect.paths import conf_dir as _conf_dir


def register_configs(policies: list[str] | tuple[str, ...] = ()) -> None:
    """Register the dataclass defaults with Hydra: `cell/sim_base`, `primitives/paper_base` and,
    for each named policy, `policy_defaults/<name>` from its class's `Params` (found through the
    `_target_` of `conf/policy/<name>.yaml`, imported only when that policy is used)."""
    from hydra.core.config_store import ConfigStore  # at call time: keeps hydra out of start-up

    cs = ConfigStore.instance()
    cell = {"_target_": "collect.cell.sim.SimCell", "_convert_": "all", **dataclasses.asdict(SimCellConfig())}
    cs.store(group="cell", name="sim_base", node=cell)
    cs.store(group="primitives", name="paper_base", node=dataclasses.asdict(PrimitiveConfig()))
    for name in policies:
        target = policy_target(name)
        cs.store(
            group="policy_defaults", name=name, node={"_target_": target, **defaults_of(policy_class(target).Params)}
        )


def policy_names() -> list[str]:
    return sorted(p.stem for p in (conf_dir() / "policy").glob("*.yaml"))


def policy_target(name: str) -> str:
    path = conf_dir() / "policy" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"policy={name!r}: unknown; expected one of {policy_names()}")
    target = OmegaConf.load(path).get("_target_")
    if not target:
        raise ConfigError(f"{path}: no _target_ naming the policy class")
    return str(target)


def policy_class(target: str):
    """The policy class of a `_target_` such as `collect.policies.baselines.RandomPolicy.for_cell`."""
    from hydra.utils import get_class  # at call time: keeps hydra out of start-up

    return get_class(target.rsplit(".", 1)[0] if target.endswith(".for_cell") else target)


def _default_policy(primary) -> list[str]:
    """The policy a primary config selects in its defaults list, if any."""

    for entry in OmegaConf.load(primary).get("defaults", []) if Path(primary).is_file() else []:
        if isinstance(entry, dict) or hasattr(entry, "keys"):
            if "policy" in entry:
                return [str(entry["policy"])]
    return []


def compose(overrides: list[str] | None = None, config_name: str = "collect"):
    """The composed Hydra config of conf/ (the composition root) with command-line overrides."""
    from hydra import compose as hydra_compose  # at call time: keeps hydra out of start-up
    from hydra import initialize_config_dir  # at call time: keeps hydra out of start-up
    from hydra.core.global_hydra import GlobalHydra  # at call time: keeps hydra out of start-up

    conf_dir = _conf_dir()
    if not conf_dir.is_dir():
        raise FileNotFoundError(f"{conf_dir}: foldcell's Hydra configs are missing (install from a source checkout)")
    overrides = list(overrides or [])
    chosen = [o.split("=", 1)[1] for o in overrides if o.startswith("policy=")]
    register_configs(
        policies=[c for part in chosen for c in part.split(",")] or _default_policy(conf_dir / f"{config_name}.yaml")
    )
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=overrides)


DEFAULT_CELL_TARGET = "collect.cell.sim.SimCell"


# Keys added to the simulated cell's config after logs were first written, each with the value that
# gives the cell as it was before the key existed (MuJoCo's pyramidal cones, no mat priority, jaws
# that never slip or reach deeper). A logged config records every key of its day, so one without
# these was collected on that older cell, whatever today's defaults are.
ADDED_CELL_KEYS = {
    ("physics", "mat_priority"): 0,
    ("physics", "cone"): "pyramidal",
    ("tool", "grasp_strength"): 0.0,
    ("tool", "grasp_depth"): 0.0,
    ("tool", "pinch_relief"): 0.0,
    ("tool", "edge_catch_radius"): None,
}

# Sections added to the simulated cell's config after logs were first written, whose defaults give
# the cell as it was before (`look`: no randomisation).
ADDED_CELL_SECTIONS = ("look",)


# The cells a config read back from a log (or a dataset) may rebuild. A log may come from anyone, so
# it does not choose what is built: any other `_target_`, at any depth, is refused, never instantiated.
LOGGED_CELL_TARGETS = (DEFAULT_CELL_TARGET,)
# Where classes named by a `_target_` lived when older logs and run directories were written: read
# as today's, so such a log rebuilds its cell and such a run resumes.
MOVED_TARGETS = {
    "collect.sim": "collect.cell.sim",
    "collect.oracle": "collect.policies.oracle",
    "collect.human": "collect.policies.human",
    "collect.fold": "collect.policies.folding",
    **{
        f"collect.policies.{c}": f"collect.policies.baselines.{c}"
        for c in ("RandomPolicy", "EdgePullPolicy", "ComDropPolicy")
    },
    "train.policies": "train.learned_policies",
}


def current_target(target):
    """Today's name of a `_target_` written by an older foldcell (anything else as it is)."""
    if isinstance(target, str):
        for old, new in MOVED_TARGETS.items():
            if target == old or target.startswith(old + "."):
                return new + target[len(old) :]
    return target


def current_targets(value):
    """`value` (a config read back from a file) with every `_target_` at today's name."""
    if isinstance(value, Mapping):
        return {k: current_target(v) if k == "_target_" else current_targets(v) for k, v in value.items()}
    if isinstance(value, list):
        return [current_targets(v) for v in value]
    return value


def _logged_targets(value, path: str):
    if isinstance(value, Mapping):
        for k, v in value.items():
            if k == "_target_" and path != "cell":
                yield f"{path}._target_", v
            yield from _logged_targets(v, f"{path}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _logged_targets(v, f"{path}[{i}]")


def logged_cell_config(cell: Mapping[str, Any]) -> dict:
    """A simulated cell's config as read back from a log (every key it had then), with the keys
    added since (ADDED_CELL_KEYS) at their value from before, so the cell rebuilt from it is the one
    the log was collected on. A partial mapping of overrides is returned as is. A `_target_` other
    than one of LOGGED_CELL_TARGETS, or any nested one, raises ConfigError: nothing of it is built."""
    if not isinstance(cell, Mapping):
        raise ConfigError(f"the logged cell config is a {type(cell).__name__}, not a mapping of the cell's settings")
    target = current_target(cell.get("_target_", DEFAULT_CELL_TARGET))
    if target not in LOGGED_CELL_TARGETS:
        raise ConfigError(
            f"refused, the logged cell._target_={target!r}: a log does not choose what is built "
            f"(a logged cell is one of {', '.join(LOGGED_CELL_TARGETS)})"
        )
    for where, value in _logged_targets(cell, "cell"):
        raise ConfigError(f"refused, the logged {where}={value!r}: a log does not choose what is built")
    cfg = {k: dict(v) if isinstance(v, Mapping) else v for k, v in dict(cell).items()}
    if "_target_" in cfg:
        cfg["_target_"] = target
    if cfg.get("_target_", DEFAULT_CELL_TARGET) != DEFAULT_CELL_TARGET or not all(
        f.name in cfg for f in dataclasses.fields(SimCellConfig) if f.name not in ADDED_CELL_SECTIONS
    ):
        return cfg
    for section in ADDED_CELL_SECTIONS:  # a log from before the section: its defaults are the cell it had
        cfg.setdefault(section, {})
    for (section, key), before in ADDED_CELL_KEYS.items():
        cfg[section].setdefault(key, before)
    return cfg


def make_cell(cell=None):
    """A `Cell` from its config: a mapping with a `_target_` (as `conf/cell/*.yaml` compose), a
    mapping of the default simulated cell's overrides, or a cell itself (returned as is)."""
    from hydra.utils import instantiate  # at call time: keeps hydra out of start-up

    if isinstance(cell, Cell):
        return cell
    cfg = dict(cell or {})
    cfg.setdefault("_target_", DEFAULT_CELL_TARGET)
    cfg.setdefault("_convert_", "all")
    return instantiate(cfg)


def cell_max_workers(cell: Mapping[str, Any] | None) -> tuple[int | None, str]:
    """How many processes may drive the cell a config builds (`Cell.max_workers`; None: any) and its
    class's name, read from the class without building it (a real cell would connect)."""
    from hydra.utils import get_class  # at call time: keeps hydra out of start-up

    cls = get_class(current_target(dict(cell or {}).get("_target_", DEFAULT_CELL_TARGET)))
    return getattr(cls, "max_workers", None), cls.__name__


def hydra_error_line(err: BaseException, unknown_key_hint: str, config: str = "the config") -> str:
    """Hydra's composition error as one line: the override and what is wrong with it (an unknown
    key gets `unknown_key_hint`: where the keys are)."""

    text = str(err)
    m = re.search(r"Could not override '([^']+)'", text)
    if m:
        return f"{m.group(1)}: no such key in {config}; check its spelling ({unknown_key_hint})"
    lines = []
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("Config search path"):
            break
        if raw.startswith("\t") and lines:  # a list of options under its heading
            lines[-1] += (": " if lines[-1].endswith("'") else ", ") + line
        elif line and not line.startswith(("full_key:", "object_type=", "reference_type=")):
            lines.append(line.rstrip(":."))
    return "; ".join(lines) or type(err).__name__
