"""A non-editable install of foldcell's wheel ships its Hydra configs (conf/) and collects from anywhere.

The wheel is built from a copy of the working tree (an in-tree build would write build/ and
*.egg-info into the checkout), with no index and no build isolation: nothing is downloaded. It is
installed into a fresh venv that cannot see the source tree; the heavy dependencies (torch, mujoco,
...) come from this interpreter's site-packages through a plain path line in a .pth file, which adds
that directory without running the .pth files inside it, so the editable-install hook of foldcell
there stays off (asserted: `collect` imports from the fresh venv).
"""

import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from collect.recording.log import read_episode

ROOT = Path(__file__).resolve().parents[1]
IGNORED = (".git", ".venv", "__pycache__", "*.egg-info", "build", "dist", "runs", "data", "outputs", "multirun")


def _copy_tree(dst: Path) -> None:
    """The working tree as git sees it (tracked and untracked, not ignored files), else all but IGNORED."""
    try:
        listed = (
            subprocess.run(
                ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                cwd=ROOT,
                capture_output=True,
                check=True,
                timeout=30,
            )
            .stdout.decode()
            .split("\0")
        )
    except (OSError, subprocess.SubprocessError):
        shutil.copytree(ROOT, dst, ignore=shutil.ignore_patterns(*IGNORED))
        return
    for rel in filter(None, listed):
        src = ROOT / rel
        if src.is_file():  # tracked but deleted in the working tree: skipped
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


def _run(cmd, **kw):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300, **kw)
    assert r.returncode == 0, f"{cmd}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python of a fresh venv with the foldcell wheel installed, its site-packages, an unrelated cwd)."""
    tmp = tmp_path_factory.mktemp("packaging")
    src, dist, venv = tmp / "src", tmp / "dist", tmp / "venv"
    _copy_tree(src)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    _run([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index", "-w", dist, src])
    (wheel,) = dist.glob("foldcell-*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip())
    _run([*pip, "install", "-q", "--no-deps", "--no-index", "--target", site, wheel])
    deps = dict.fromkeys(sysconfig.get_path(k) for k in ("purelib", "platlib"))  # this interpreter's: torch, ...
    (site / "foldcell-test-deps.pth").write_text("".join(f"{p}\n" for p in deps))
    elsewhere = tmp / "elsewhere"  # unrelated, with a user's own Hydra conf/ that must not shadow foldcell's
    (elsewhere / "conf").mkdir(parents=True)
    (elsewhere / "conf" / "__init__.py").write_text("")
    (elsewhere / "conf" / "config.yaml").write_text("user: 1\n")
    return python, site, elsewhere


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    env["MUJOCO_GL"] = "egl"
    return env


def test_wheel_installs_every_config_beside_collect(installed):
    python, site, elsewhere = installed
    r = _run(
        [python, "-c", "import collect, collect.paths; print(collect.__file__); print(collect.paths.conf_dir())"],
        cwd=elsewhere,
        env=_env(),
    )
    collect_file, conf = (Path(line) for line in r.stdout.split())
    assert collect_file.is_relative_to(site), f"collect imported from {collect_file}, not the fresh install"
    assert not collect_file.is_relative_to(ROOT)
    assert conf == site / "conf"
    assert (conf / "policy" / "rand.yaml").is_file()
    shipped = {p.relative_to(conf) for p in conf.rglob("*.yaml")}
    source = {p.relative_to(ROOT / "conf") for p in (ROOT / "conf").rglob("*.yaml")}
    assert shipped == source  # every group (policy, cell, dagger, experiment, model, trainer, ...)


def test_collect_rand_from_an_unrelated_directory(installed, tmp_path):
    python, site, elsewhere = installed
    out = tmp_path / "out"
    _run(
        [python, "-m", "collect", "rand", "--n", "4", "--reset-every", "2", "--workers", "1", "--out", out],
        cwd=elsewhere,
        env=_env(),
    )
    episodes = sorted((out / "episodes").glob("*.mcap"))
    assert episodes and not list((out / "episodes").glob("*.part"))
    logs = [read_episode(p, salvage=False) for p in episodes]
    assert all(e.complete for e in logs) and sum(len(e.steps) for e in logs) == 4


def test_missing_conf_is_a_clear_error(tmp_path):
    """conf_dir() names the directory it expected (beside `collect`) and what is missing there."""
    pkg = tmp_path / "collect"
    pkg.mkdir()
    shutil.copy2(ROOT / "collect" / "paths.py", pkg / "paths.py")
    spec = importlib.util.spec_from_file_location("foldcell_paths_copy", pkg / "paths.py")
    paths = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(paths)
    with pytest.raises(FileNotFoundError, match=r"config directory .*conf does not exist"):
        paths.conf_dir()
    (tmp_path / "conf").mkdir()
    with pytest.raises(FileNotFoundError, match="has no collect.yaml"):
        paths.conf_dir()
    (tmp_path / "conf" / "collect.yaml").write_text("")
    assert paths.conf_dir() == (tmp_path / "conf").resolve()
