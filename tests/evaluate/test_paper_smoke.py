"""`python -m evaluate paper --profile smoke`: the whole chain from nothing to the three tables."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_smoke_profile_runs_the_whole_chain_and_resumes(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "evaluate",
        "paper",
        "--profile",
        "smoke",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "paper"),
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    paper = (tmp_path / "paper" / "paper.md").read_text()
    for title in (
        "Flattening (the paper's Table 1)",
        "Ablations (the paper's Table 3)",
        "Folding (the paper's Table 2)",
        "Wall time per stage",
    ):
        assert title in paper
    for row in ("`lp0ap1`", "`drop`", "`idyn`", "`kp`", "`crl`", "No Recovery", "`lp0lp1`", "`a_asm`"):
        assert row in paper, row
    # the pick rule is chosen on val crumples, and the tables' LP0AP1-based rows run with it
    import json

    chosen = json.loads((tmp_path / "paper" / "stages" / "pick_rule.json").read_text())
    assert (
        chosen["split"] == "val" and chosen["rule"] in ("sample", "paper_code") and "chosen on the val split" in paper
    )
    for table in ("flatten", "ablations", "fold"):
        run = json.loads((tmp_path / "paper" / "eval" / table / "run.json").read_text())
        assert run["protocol"]["split"] == "test"
        assert all(
            a["policy"]["pick_rule"] == chosen["rule"] for a in run["algorithms"].values() if "pick_rule" in a["policy"]
        )
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout.count("kept") == 13  # every stage is reused


def test_a_stage_stopped_part_way_reports_the_wall_time_of_every_attempt(tmp_path):
    import time

    from evaluate.experiments.paper_pipeline import Pipeline

    pipe = Pipeline(tmp_path, {}, workers=1)

    def interrupted():
        time.sleep(0.3)
        raise KeyboardInterrupt  # as a session ending part-way through the stage

    with pytest.raises(KeyboardInterrupt):
        pipe.run("rand", interrupted)
    assert pipe.done("rand") is None  # not finished: it will run again
    record = pipe.run("rand", lambda: (time.sleep(0.2), {"n": 1})[1])
    assert record["attempts"] == 2 and record["seconds"] >= 0.5 and record["n"] == 1
    assert not (tmp_path / "stages" / "rand.running.json").exists()
    assert pipe.run("rand", lambda: {"n": 2}) == record  # a finished stage is reused
