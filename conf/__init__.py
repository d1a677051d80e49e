"""foldcell's Hydra configs (the composition root of collect/train/datasets).

This file only makes `conf/` a data package so that a (non-editable) wheel ships it with all its
groups (pyproject.toml: each group a namespace subpackage, `*.yaml` package data). Nothing imports it: `conf` is a
generic top-level name, so foldcell never resolves it through `import conf` (a user's own Hydra
`conf/` in the working directory would shadow it). `collect.paths.conf_dir()` finds this directory
by location instead, beside the `collect` package of the same foldcell install. Hydra skips this
file and `__pycache__` when it lists config groups.
"""
