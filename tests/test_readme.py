"""The README's Python example runs as written, with a red and a blue shirt."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return next(b for b in blocks if "SimCell(" in b)


@pytest.mark.parametrize("colour", ["red", "blue"])
def test_the_readme_example_runs_and_measures_coverage(colour, tmp_path):
    code = example().replace('"color": "red"', f'"color": "{colour}"')
    r = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    before, after = re.findall(r"([\d.]+)%", r.stdout)
    assert 10 < float(before) < 90 and 10 < float(after) <= 110  # a crumpled shirt, then one pull
