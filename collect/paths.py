"""Where foldcell's Hydra configs (`conf/`, the composition root) are found."""

from __future__ import annotations

from pathlib import Path

# The composition root's primary config: a `conf/` without it is not foldcell's.
_SENTINEL = "collect.yaml"


def conf_dir() -> Path:
    """foldcell's Hydra config directory, `conf/`, the sibling of the `collect` package.

    A source checkout (and so an editable install) has it at the top level, beside `collect/`; a
    wheel installs it as the data package `conf` (pyproject.toml ships all its *.yaml) into the
    same site-packages as `collect`. It is found by location on purpose, not by `import conf` /
    importlib.resources: `conf` is a generic top-level name, and a user's own Hydra `conf/` in the
    working directory (first on sys.path) would be imported instead. The sibling of this package
    is always the one of foldcell's own install. A real directory, as Hydra's
    `initialize_config_dir` needs (a zipped install has none, and is reported as missing).
    """
    package = Path(__file__).resolve().parent
    conf = package.parent / "conf"
    if not conf.is_dir():
        problem = "does not exist"
    elif not (conf / _SENTINEL).is_file():
        problem = f"has no {_SENTINEL}"
    else:
        return conf
    raise FileNotFoundError(
        f"foldcell's Hydra config directory {conf} {problem}: it must sit beside the collect package "
        f"({package}) with conf/{_SENTINEL} and its groups (conf/policy, conf/cell, ...). A foldcell wheel "
        "installs it as the `conf` package; reinstall foldcell (`pip install .` from a source checkout), "
        "or run from a checkout that has conf/ at its top level."
    )
