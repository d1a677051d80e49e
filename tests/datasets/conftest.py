import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory):
    """A small real RAND run: 7 transitions in 3 episodes (3, 3, 1), collected once per session."""
    out = tmp_path_factory.mktemp("runs") / "rand"
    cmd = [
        sys.executable,
        "-m",
        "collect",
        "rand",
        "--n",
        "7",
        "--reset-every",
        "3",
        "--seed",
        "5",
        "--workers",
        "1",
        "primitives.crumple_drops=2",
        "--out",
        str(out),
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return out
