"""`python -m evaluate paper --profile smoke`: the whole chain from nothing to the three tables."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_smoke_profile_runs_the_whole_chain_and_resumes(tmp_path):
    cmd = [sys.executable, "-m", "evaluate", "paper", "--profile", "smoke", "--workers", "2", "--out", str(tmp_path / "paper")]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    paper = (tmp_path / "paper" / "paper.md").read_text()
    for title in ("Flattening (the paper's Table 1)", "Ablations (the paper's Table 3)", "Folding (the paper's Table 2)", "Wall time per stage"):
        assert title in paper
    for row in ("`lp0ap1`", "`drop`", "`idyn`", "`kp`", "`crl`", "No Recovery", "`lp0lp1`", "`a_asm`"):
        assert row in paper, row
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout.count("kept") == 12  # every stage is reused
