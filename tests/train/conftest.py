import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def labelled_dataset(tmp_path_factory):
    """A real RAND run (8 transitions, 2 episodes) built into a dataset and labelled by the oracle."""
    base = tmp_path_factory.mktemp("train-data")
    run = base / "run"
    cmd = [
        sys.executable,
        "-m",
        "collect",
        "rand",
        "--n",
        "8",
        "--reset-every",
        "4",
        "--seed",
        "2",
        "--workers",
        "1",
        "primitives.crumple_drops=2",
        "--out",
        str(run),
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    from datasets.build import build
    from datasets.labels import label_with_oracle

    ds = base / "ds"
    build([run], ds, ["test"])
    label_with_oracle(ds)
    return ds
