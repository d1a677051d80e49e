"""Hostile inputs to `python -m train` and `python -m evaluate`, on a real labelled dataset, a real
trained checkpoint, a KP checkpoint given where a pick model is needed, and damaged checkpoint files.

Each bad input gets a non-zero exit, one line naming the bad file, field or value and what was
expected, no traceback, and leaves the files already there byte-identical; paths with spaces and
non-ASCII letters work (a real training run and a real evaluation). The commands run in this
process where they can: `train.__main__.precheck` is everything `python -m train` does before Hydra
starts a job, `evaluate.__main__.main(argv)` the whole evaluation command. An evaluation killed with
-9 and re-run: tests/evaluate/test_resume.py. Collect, datasets and the GUI:
tests/datasets/test_hostile_inputs_collect_datasets.py; every input and its line: docs/security.md.
"""

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hostile import (
    cli,
    damaged_copies,
    disk_full,
    kp_checkpoint,
    read_only,
    refusal,
    shown_lines,
    snapshot,
)

from collect.__main__ import main as collect_main
from evaluate.__main__ import main as evaluate_main
from train.__main__ import precheck

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["model.net.backbone=resnet18", "data.resolution=64", "data.num_workers=0"]
COLLECT_QUICK = ["--workers", "1", "--reset-every", "1", "primitives.crumple_drops=2"]
SMALL = ["--trials", "1", "--max-actions", "1", "--workers", "1", "primitives.crumple_drops=2"]


def train_main(argv: list[str]) -> int:
    """`python -m train ARGV` up to Hydra: its refusals (and `inspect`) in this process."""
    code = precheck(argv)
    assert code is not None, f"{argv}: not refused before Hydra"
    return code


@pytest.fixture(scope="module")
def files(labelled_dataset, tmp_path_factory):
    """The user's files: the labelled dataset, a text file, a KP checkpoint, damaged checkpoints, and a
    pick_fcn model really trained (one epoch) by `python -m train` from and into paths with spaces and
    non-ASCII letters."""
    base = tmp_path_factory.mktemp("hostile-train")
    notes = base / "notes.txt"
    notes.write_text("my notes\n")
    kp = kp_checkpoint(base / "kp.ckpt")
    random_log = base / "random.mcap"
    random_log.write_bytes(os.urandom(4096))
    data = base / "data sets" / "dätä ✓"
    shutil.copytree(labelled_dataset, data)
    run = base / "train runs" / "rün ü"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "train",
            f"data.path={data}",
            f"hydra.run.dir={run}",
            *QUICK,
            "trainer.max_epochs=1",
            "data.val_fraction=0.3",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "TQDM_DISABLE": "1"},
    )
    return {
        "base": base,
        "ds": labelled_dataset,
        "notes": notes,
        "kp": kp,
        "ckpt_bad": damaged_copies(kp, base / "ckpts"),
        "data": data,
        "run": run,
        "train": r,
        "random_log": random_log,
    }


# ---- python -m train -----------------------------------------------------------------------------


def test_a_training_run_from_and_into_paths_with_spaces_and_non_ascii_letters_works(files):
    r, run = files["train"], files["run"]
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert f"-> {run / 'checkpoints' / 'best.ckpt'}" in r.stdout and (run / "checkpoints" / "best.ckpt").is_file()
    assert f"path: {files['data']}" in (run / "config.yaml").read_text()


def test_train_refuses_bad_overrides_and_values_in_one_line_before_anything_is_written(files, tmp_path, capsys):
    ds = files["ds"]
    out = tmp_path / "run"
    cases = [
        (["trainer.max_epochs=-3"], 1, "error: trainer.max_epochs=-3: expected an integer >= 1"),
        (["trainer.max_epochs=abc"], 1, "error: trainer.max_epochs='abc': expected an integer >= 1"),
        (["trainer.max_epochs=0"], 1, "error: trainer.max_epochs=0: expected an integer >= 1"),
        (["data.batch_size=0"], 1, "error: data.batch_size=0: expected an integer >= 1"),
        (["optimizer.lr=abc"], 1, "error: optimizer.lr='abc': expected a number > 0"),
        (
            ["model.net.backbone=resnet9000"],
            1,
            "error: model.net (train.models.HeatmapFCN): backbone='resnet9000': expected one of ['resnet18', "
            "'resnet34']",
        ),
        (["nosuch=1"], 2, "error: nosuch: no such key in the train config; check its spelling"),
        (["trainer.nosuch=1"], 2, "error: trainer.nosuch: no such key in the train config; check its spelling"),
        (["+foo=1"], 1, "error: unknown key(s) ['foo'] (from +key=value?); expected some of"),
        (
            ["model=nosuch"],
            2,
            "error: In 'train': Could not find 'model/nosuch'; Available options in 'model': crl, fold_fcn, idyn, "
            "kp_fcn, pick_fcn",
        ),
        (
            [f"data.path={tmp_path / 'nosuch'}"],
            1,
            f"error: data.path={tmp_path / 'nosuch'}: not a dataset directory (no manifest.json)",
        ),
        (
            [f"data.path={tmp_path / 'nö such'}"],
            1,
            f"error: data.path={tmp_path / 'nö such'}: not a dataset directory (no manifest.json)",
        ),
        (
            [f"data.path={files['notes']}"],
            1,
            f"error: data.path={files['notes']}: not a dataset directory (no manifest.json)",
        ),
    ]
    before = snapshot(ds)
    for argv, code, message in cases:
        line = refusal(train_main, [f"data.path={ds}", *QUICK, f"hydra.run.dir={out}", *argv], capsys, code)
        assert line.startswith(message), (argv, line)
        assert not out.exists(), argv
    assert snapshot(ds) == before


def test_train_run_directory_that_is_a_file_or_read_only_is_one_line(files, tmp_path, capsys):
    notes = files["notes"]
    before = snapshot(notes)
    line = refusal(train_main, [f"data.path={files['ds']}", *QUICK, f"hydra.run.dir={notes}"], capsys, 2)
    assert line == f"error: hydra.run.dir={notes}: exists and is not a directory; expected a new or a run directory"
    assert snapshot(notes) == before
    with read_only(tmp_path / "locked") as locked:
        line = refusal(train_main, [f"data.path={files['ds']}", *QUICK, f"hydra.run.dir={locked / 'run'}"], capsys, 2)
    assert (
        line == f"error: hydra.run.dir={locked / 'run'}: cannot create the directory (Permission denied); "
        "choose another hydra.run.dir"
    )
    assert not any(locked.iterdir())


def test_a_training_run_on_a_full_disk_is_one_line_and_writes_no_config_or_checkpoint(files, tmp_path):
    """`python -m train` itself (Hydra's job), in a process whose run-file writes fail as on a full disk."""
    out = tmp_path / "run"
    argv = [f"data.path={files['ds']}", f"hydra.run.dir={out}", *QUICK, "trainer.max_epochs=1"]
    code = (
        "import runpy, sys\nimport hostile, train.run\ntrain.run.write_atomic = hostile.disk_full\n"
        f"sys.argv = ['train', *{argv!r}]\nrunpy.run_module('train', run_name='__main__', alter_sys=True)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "TQDM_DISABLE": "1", "PYTHONPATH": str(ROOT / "tests")},
    )
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert shown_lines(r.stderr) == [
        f"error: {out / 'config.yaml'}: the disk is full (no space left on device); fix that and re-run the "
        "same command (a stopped run resumes from its last.ckpt)"
    ], r.stderr
    assert not (out / "config.yaml").exists() and not (out / "checkpoints").exists()


def test_train_inspect_names_a_truncated_random_empty_or_missing_checkpoint(files, tmp_path, capsys):
    bad = files["ckpt_bad"]
    cases = [
        (bad["truncated"], f"error: ckpt={bad['truncated']}: truncated or damaged ("),
        (
            bad["random"],
            f"error: ckpt={bad['random']}: not a torch checkpoint (its bytes are neither a torch zip archive nor a "
            "pickle)",
        ),
        (bad["empty"], f"error: ckpt={bad['empty']}: an empty file (0 bytes), not a checkpoint"),
        (tmp_path / "nosuch.ckpt", f"error: ckpt={tmp_path / 'nosuch.ckpt'}: no such checkpoint file"),
        (files["notes"], f"error: ckpt={files['notes']}: not a torch checkpoint"),
    ]
    for path, message in cases:
        assert refusal(train_main, ["inspect", path], capsys, 2).startswith(message)


# ---- python -m evaluate --------------------------------------------------------------------------


def test_evaluate_refuses_bad_policies_counts_and_overrides_in_one_line(files, tmp_path, capsys):
    out = tmp_path / "eval"
    cases = [
        (["--policies", "nosuch"], "--policies: 'nosuch' is not a policy; expected some of a_asm, aep,"),
        (["--policies", "rand,rand"], "--policies: rand listed twice; list each policy once"),
        (["--policies", "rand,"], "--policies='rand,': expected a comma-separated list of policies"),
        (["--policies", "rand", "--trials", "0"], "--trials=0: expected a positive number of trials"),
        (["--policies", "rand", "--trials", "-2"], "--trials=-2: expected a positive number of trials"),
        (
            ["--policies", "rand", "--trials", str(10**20)],
            f"--trials={10**20}: expected a positive number of trials, at most 100,000",
        ),
        (["--policies", "rand", "--trials", "abc"], "argument --trials: invalid int value: 'abc'"),
        (["--policies", "rand", "--max-actions", "0"], "--max-actions=0: expected a positive number of actions"),
        (
            ["--policies", "rand", "--max-actions", str(10**9)],
            f"--max-actions={10**9}: expected a positive number of actions, at most 10,000",
        ),
        (["--policies", "rand", "--workers", "0"], "--workers=0: expected a positive number of processes"),
        (
            ["--policies", "aep", "policy.k_far=abc"],
            "aep: the policy config (collect.policies.baselines.EdgePullPolicy.for_cell): policy.k_far=abc: "
            "expected a number",
        ),
        (
            ["--policies", "aep", "policy.nosuch=1"],
            "policy.nosuch=1: none of the policies aep has the parameter 'nosuch'",
        ),
        (["--policies", "aep", "cell.nosuch=1"], "cell.nosuch: no such key in the config; check its spelling"),
        (
            ["--policies", "aep", "+foo=1"],
            "+foo: unknown key(s) ['foo']; overrides set keys under cell., primitives. and policy. only",
        ),
        (
            ["--policies", "rand", "--seed", "-1"],
            "--seed=-1: expected a non-negative integer (trial i starts from the crumple of (split, seed, i))",
        ),
        (["--policies", "rand", "--bogus"], "flatten: unrecognized '--bogus'"),
    ]
    for argv, message in cases:
        line = refusal(evaluate_main, ["flatten", *argv, "--out", out], capsys, 2)
        assert message in line, (argv, line)
        assert not out.exists(), argv
    bad = files["ckpt_bad"]
    others = [
        (
            ["calibrate", "--crumples", "1", "--seed", "-1"],
            2,
            "--seed=-1: expected a non-negative integer (crumple i is seeded from (split, seed, i))",
        ),
        (["calibrate", "--crumples", str(10**9)], 2, "--crumples=1000000000: expected at most 100,000"),
        (
            ["fold", "--policies", "fold_oracle", *SMALL, "--demo", bad["random"]],
            2,
            f"error: demo={bad['random']}: not a fold demonstration (not a .npz archive); "
            "expected one written by FoldDemonstration.save",
        ),
        (
            ["fold", "--policies", "fold_oracle", *SMALL, "--demo", bad["empty"]],
            2,
            f"error: demo={bad['empty']}: not a fold demonstration (an empty file)",
        ),
        (
            ["fold", "--policies", "rand", *SMALL],
            2,
            "--policies: 'rand' is a flattening policy (evaluate flatten); fold evaluates folding policies",
        ),
        (
            ["sweep", files["notes"], "--policy", "lp0ap1"],
            2,
            f"error: {files['notes']}: not a directory; expected a Hydra multirun directory",
        ),
        (["ablations", "--policy", "aep", "--trials", "0"], 2, "--trials=0: expected a positive number of trials"),
        (
            ["drop-fit", files["random_log"]],
            1,
            f"error: {files['random_log']}: not a readable MCAP episode log: not an MCAP file",
        ),
    ]
    for argv, code, message in others:
        line = refusal(evaluate_main, [*argv, "--out", out], capsys, code)
        assert message in line, (argv, line)
        assert not out.exists(), argv


def test_evaluate_refuses_a_kp_checkpoint_for_lp0ap1_and_damaged_checkpoints_before_the_out_exists(
    files, tmp_path, capsys
):
    out = tmp_path / "eval"
    bad = files["ckpt_bad"]
    cases = [
        (
            files["kp"],
            f"error: lp0ap1: the policy config (train.learned_policies.LP0AP1Policy.for_cell): ckpt={files['kp']}: "
            "a 'kp_fcn' checkpoint; this policy needs one of ['pick_fcn']",
        ),
        (bad["truncated"], f"error: ckpt={bad['truncated']}: truncated or damaged ("),
        (bad["random"], f"error: ckpt={bad['random']}: not a torch checkpoint"),
        (bad["empty"], f"error: ckpt={bad['empty']}: an empty file (0 bytes), not a checkpoint"),
        (tmp_path / "nosuch.ckpt", f"error: ckpt.lp0ap1={tmp_path / 'nosuch.ckpt'}: no such checkpoint file"),
    ]
    for ckpt, message in cases:
        before = snapshot(ckpt)
        line = refusal(
            evaluate_main, ["flatten", "--policies", "lp0ap1", f"ckpt.lp0ap1={ckpt}", *SMALL, "--out", out], capsys, 2
        )
        assert line.startswith(message), line
        assert not out.exists() and snapshot(ckpt) == before


def test_evaluate_out_that_is_a_file_a_dataset_read_only_or_on_a_full_disk_is_one_line_and_nothing_is_touched(
    files, tmp_path, capsys, monkeypatch
):
    notes, ds = files["notes"], files["ds"]
    expected = (
        "expected a new path, an empty directory or an evaluation directory (with run.json); it was left as it is"
    )
    for out, what in (
        (notes, "exists and is not a directory"),
        (ds, "holds files that are not an evaluation's (no run.json; e.g. episodes.parquet)"),
    ):
        before = snapshot(out)
        line = refusal(evaluate_main, ["flatten", "--policies", "rand", *SMALL, "--out", out], capsys, 2)
        assert line == f"error: --out={out}: {what}; {expected}"
        assert snapshot(out) == before

    other = tmp_path / "other"
    other.mkdir()
    (other / "run.json").write_text("[1, 2]")  # JSON, but not an evaluation's
    for argv in (["flatten", "--policies", "rand", *SMALL, "--out", other], ["report", other]):
        line = refusal(evaluate_main, argv, capsys, 2)
        assert "run.json" in line and (
            "is not a flatten evaluation's" in line or "not the run.json of an evaluation" in line
        ), line
    assert sorted(p.name for p in other.iterdir()) == ["run.json"]

    with read_only(tmp_path / "locked") as locked:
        line = refusal(evaluate_main, ["flatten", "--policies", "rand", *SMALL, "--out", locked / "eval"], capsys, 2)
    assert (
        line == f"error: --out={locked / 'eval'}: cannot create the directory (Permission denied); choose another --out"
    )
    assert not any(locked.iterdir())

    monkeypatch.setattr("evaluate.running.run.write_atomic", disk_full)  # run.json, the evaluation's first file
    out = tmp_path / "full"
    line = refusal(evaluate_main, ["flatten", "--policies", "rand", *SMALL, "--out", out], capsys, 1)
    assert line == (
        f"error: {out / 'run.json'}: the disk is full (no space left on device); complete trials are kept: "
        "fix that and re-run the same command to resume"
    )
    assert not (out / "run.json").exists() and not (out / "logs").exists()


def test_an_evaluation_of_a_checkpoint_at_a_path_with_spaces_and_non_ascii_letters_into_one_works(
    files, tmp_path, capsys
):
    assert files["train"].returncode == 0, files["train"].stderr[-3000:]
    ckpt = files["run"] / "checkpoints" / "best.ckpt"
    out = tmp_path / "évaluations ✓" / "lp0ap1 run"
    code, stdout, err = cli(
        evaluate_main, ["flatten", "--policies", "lp0ap1", f"ckpt.lp0ap1={ckpt}", *SMALL, "--out", out], capsys
    )
    assert code == 0 and "Traceback" not in err, err[-3000:]
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["algorithm"], r["trial"]) for r in rows] == [("lp0ap1", "0")] and (out / rows[0]["log"]).is_file()
    assert f"{out}: 1 trials (1 run now" in stdout


def retrain_in_place(ckpt: Path) -> None:
    """Other, consistent weights at the same path, as a retraining there (`train_round`) leaves them."""
    torch = pytest.importorskip("torch")
    from train.checkpoints import network_weights, weights_sha256

    saved = torch.load(ckpt, map_location="cpu", weights_only=False)  # our own file, just written
    key = next(k for k, v in saved["state_dict"].items() if v.is_floating_point())
    saved["state_dict"][key] = saved["state_dict"][key] + 1.0
    saved["foldcell"]["weights_sha256"] = weights_sha256(network_weights(saved["state_dict"]))
    torch.save(saved, ckpt)


def test_resuming_an_evaluation_whose_checkpoint_was_retrained_at_the_same_path_is_refused(files, tmp_path, capsys):
    """Trials of the old model are not mixed with the new one's: the checkpoint file's sha256 is
    part of what a resumed evaluation must match."""
    assert files["train"].returncode == 0, files["train"].stderr[-3000:]
    ckpt = tmp_path / "model.ckpt"
    shutil.copy(files["run"] / "checkpoints" / "best.ckpt", ckpt)
    out = tmp_path / "eval"
    argv = ["flatten", "--policies", "lp0ap1", f"ckpt.lp0ap1={ckpt}", *SMALL, "--out", out]
    code, _, err = cli(evaluate_main, argv, capsys)
    assert code == 0, err[-3000:]
    retrain_in_place(ckpt)
    before = snapshot(out)
    line = refusal(evaluate_main, argv, capsys, 2)
    differs = f"error: --out={out} holds another evaluation (its run.json differs: lp0ap1.checkpoint ({ckpt})"
    assert line.startswith(differs)
    assert "file sha256" in line and "choose another --out" in line
    assert snapshot(out) == before


def test_resuming_a_collection_whose_checkpoint_was_retrained_at_the_same_path_is_refused(files, tmp_path, capsys):
    """`collect <learned policy>` and a DAgger round's rollouts: the checkpoint file's sha256 is part
    of the run's identity (run.json), so the old model's episodes are not resumed under the new one."""
    assert files["train"].returncode == 0, files["train"].stderr[-3000:]
    ckpt = tmp_path / "model.ckpt"
    shutil.copy(files["run"] / "checkpoints" / "best.ckpt", ckpt)
    out = tmp_path / "rollouts"
    argv = ["lp0ap1", "--n", "2", "--ckpt", ckpt, "--out", out, *COLLECT_QUICK]
    code, _, err = cli(collect_main, argv, capsys)
    assert code == 0, err[-3000:]
    assert json.loads((out / "run.json").read_text())["ckpt_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    code, _, err = cli(collect_main, argv, capsys)  # the same file: resumes, nothing left to do
    assert code == 0, err[-3000:]
    retrain_in_place(ckpt)
    before = snapshot(out)
    line = refusal(collect_main, argv, capsys, 1)
    assert line.startswith(f"error: {out}: its episodes were collected with another file at {ckpt} (sha256 "), line
    assert "retrained or replaced" in line and "move that directory aside" in line
    assert snapshot(out) == before
