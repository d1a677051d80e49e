"""Checkpoints are read without running code or letting the file choose what is built, carry their
provenance, and a DAgger round retrains when its data or config changed (real checkpoints, real
torch.save, real command lines)."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from side_by_side import side_by_side

from collect.cell import primitives

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["model.net.backbone=resnet18", "data.resolution=64", "data.num_workers=0", "trainer.log_every_n_steps=1"]
ENV = {**os.environ, "TQDM_DISABLE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run(*args, cwd=ROOT, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=ENV,
        check=False,
    )


def one_line(r) -> str:
    """A refusal: nonzero exit, no traceback, exactly one line on stderr."""
    assert r.returncode != 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def pick_ckpt(labelled_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("safety-pick-run")
    r = run(
        "train",
        *QUICK,
        f"data.path={labelled_dataset}",
        "trainer.max_epochs=1",
        "data.val_fraction=0.3",
        f"hydra.run.dir={out}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return out / "checkpoints" / "best.ckpt"


@pytest.fixture(scope="module")
def real_state(pick_ckpt) -> dict:
    state = torch.load(pick_ckpt, map_location="cpu", weights_only=True)
    return {
        "state_dict": state["state_dict"],
        "foldcell": state["foldcell"],
        "epoch": state["epoch"],
    }  # small: no optimiser state


class RunsAShellCommand:
    """What an attacker pickles: unpickling it calls os.system."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def crafted(path: Path, real_state: dict, foldcell: dict) -> Path:
    torch.save({"state_dict": real_state["state_dict"], "foldcell": foldcell}, path)
    return path


def refused_everywhere(ckpt: Path, tmp_path: Path, why: str) -> None:
    """`python -m train inspect`, `python -m collect` and `python -m evaluate` refuse `ckpt` in one
    line naming it, before their output directory exists."""
    line = one_line(run("train", "inspect", ckpt))
    assert f"ckpt={ckpt}" in line and why in line
    out = tmp_path / "collected"
    line = one_line(run("collect", "lp0ap1", "--ckpt", ckpt, "--n", 1, "--workers", 1, "--out", out))
    assert f"ckpt={ckpt}" in line and why in line and not out.exists()
    out = tmp_path / "evaluated"
    line = one_line(
        run("evaluate", "flatten", "--policies", "lp0ap1", "--trials", 1, f"ckpt.lp0ap1={ckpt}", "--out", out)
    )
    assert f"ckpt={ckpt}" in line and why in line and not out.exists()


def test_a_pickle_that_runs_code_is_refused_by_every_reader_and_never_runs(real_state, tmp_path):
    from train.learned_policies import CheckpointError, load_network

    marker = tmp_path / "MARKER"
    foldcell = {
        **real_state["foldcell"],
        "note": RunsAShellCommand(f"touch {marker}"),
    }  # otherwise a plausible checkpoint
    ckpt = crafted(tmp_path / "evil.ckpt", real_state, foldcell)
    with pytest.raises(
        CheckpointError, match=r"^ckpt=.*evil\.ckpt: refused, it holds code \(pickle global os\.system\)$"
    ):
        load_network(ckpt, ("pick_fcn",))
    refused_everywhere(ckpt, tmp_path, "refused, it holds code (pickle global os.system)")
    assert not marker.exists()


def test_a_target_in_the_metadata_is_refused_with_its_key_path(real_state, tmp_path):
    from train.checkpoints import provenance
    from train.learned_policies import CheckpointError, load_network

    marker, victim = tmp_path / "MARKER", tmp_path / "victim"
    victim.mkdir()
    meta = real_state["foldcell"]
    cases = {
        "system": (
            {**meta, "net": {"_target_": "os.system", "command": f"touch {marker}"}},
            "foldcell.net._target_='os.system'",
        ),
        "rmtree": (
            {**meta, "net": {"_target_": "shutil.rmtree", "path": str(victim)}},
            "foldcell.net._target_='shutil.rmtree'",
        ),
        "nested": (
            {**meta, "net": {**meta["net"], "backbone": {"_target_": "os.system", "command": f"touch {marker}"}}},
            "foldcell.net.backbone._target_='os.system'",
        ),
        "dataset": (
            {**meta, "dataset": {"path": None, "manifest_sha256": None, "splits": [{"_target_": "os.system"}]}},
            "foldcell.dataset.splits[0]._target_='os.system'",
        ),
    }
    ckpts = {name: crafted(tmp_path / f"{name}.ckpt", real_state, foldcell) for name, (foldcell, _) in cases.items()}
    inspected = dict(zip(ckpts, side_by_side(lambda ckpt: run("train", "inspect", ckpt), ckpts.values())))
    for name, (_, where) in cases.items():
        ckpt = ckpts[name]
        for read, args in ((load_network, (ckpt, ("pick_fcn",))), (provenance, (ckpt,))):
            with pytest.raises(CheckpointError, match="refused, ") as err:
                read(*args)
            assert str(err.value) == f"ckpt={ckpt}: refused, {where}: a checkpoint does not choose what is built"
        line = one_line(inspected[name])
        assert line == f"error: ckpt={ckpt}: refused, {where}: a checkpoint does not choose what is built"
    refused_everywhere(tmp_path / "system.ckpt", tmp_path, "refused, foldcell.net._target_='os.system'")
    assert not marker.exists() and victim.is_dir()


def test_network_settings_are_checked_against_the_model_class(real_state, tmp_path):
    from train.learned_policies import CheckpointError, load_network

    meta = real_state["foldcell"]
    cases = {
        "unknown key": (
            {**meta, "net": {**meta["net"], "hook": "x"}},
            "refused, foldcell.net.hook: not a setting of HeatmapFCN",
        ),
        "nested dict": (
            {**meta, "net": {**meta["net"], "backbone": {"name": "resnet18"}}},
            "refused, foldcell.net.backbone is a nested dict",
        ),
        "wrong type": (
            {**meta, "net": {**meta["net"], "out_channels": "1"}},
            "refused, foldcell.net.out_channels='1': expected int",
        ),
        "bool for int": (
            {**meta, "net": {**meta["net"], "out_channels": True}},
            "refused, foldcell.net.out_channels=True: expected int",
        ),
        "unknown model": ({**meta, "model": "evil_net"}, "foldcell.model='evil_net': not a foldcell model"),
        "another class": (
            {**meta, "net": {**meta["net"], "_target_": "train.models.CoverageCRL"}},
            "refused, foldcell.net._target_='train.models.CoverageCRL'",
        ),
    }
    for name, (foldcell, why) in cases.items():
        ckpt = crafted(tmp_path / f"{name.replace(' ', '_')}.ckpt", real_state, foldcell)
        with pytest.raises(CheckpointError) as err:
            load_network(ckpt, ("pick_fcn",))
        assert str(err.value).startswith(f"ckpt={ckpt}: {why}"), (name, str(err.value))


def test_truncated_random_and_empty_files_each_get_their_own_line(pick_ckpt, tmp_path):
    from train.learned_policies import CheckpointError, load_network

    data = pick_ckpt.read_bytes()
    files = {
        "truncated.ckpt": (data[: len(data) // 2], "truncated or damaged"),
        "random.ckpt": (np.random.default_rng(0).bytes(4096), "not a torch checkpoint"),
        "empty.ckpt": (b"", "an empty file (0 bytes)"),
    }
    for name, (content, _) in files.items():
        (tmp_path / name).write_bytes(content)
    inspected = side_by_side(lambda name: run("train", "inspect", tmp_path / name), files)
    for (name, (_, why)), r in zip(files.items(), inspected):
        ckpt = tmp_path / name
        with pytest.raises(CheckpointError) as err:
            load_network(ckpt, ("pick_fcn",))
        assert str(err.value).startswith(f"ckpt={ckpt}: {why}"), str(err.value)
        assert r.returncode == 2 and one_line(r).startswith(f"error: ckpt={ckpt}: {why}")
    torch.save({"state_dict": {"w": torch.zeros(1)}}, tmp_path / "plain.ckpt")
    with pytest.raises(CheckpointError, match="not a foldcell training checkpoint"):
        load_network(tmp_path / "plain.ckpt", ("pick_fcn",))
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        load_network(tmp_path / "missing.ckpt", ("pick_fcn",))


def test_a_checkpoint_of_another_model_is_refused_by_name(pick_ckpt):
    from train.learned_policies import CheckpointError, CRLPolicy, LP0LP1Policy

    with pytest.raises(CheckpointError, match=r"a 'pick_fcn' checkpoint; this policy needs one of \['crl'\]"):
        CRLPolicy({"ckpt": str(pick_ckpt)})
    with pytest.raises(CheckpointError, match=r"a 'pick_fcn' checkpoint; this policy needs one of \['fold_fcn'\]"):
        LP0LP1Policy({"ckpt": str(pick_ckpt)})


def test_edited_weights_are_refused(real_state, tmp_path):
    from train.learned_policies import CheckpointError, load_network

    weights = dict(real_state["state_dict"])
    name = next(k for k, v in weights.items() if v.is_floating_point())
    weights[name] = weights[name].clone()
    weights[name].view(-1)[0] += 1.0
    torch.save({"state_dict": weights, "foldcell": real_state["foldcell"]}, tmp_path / "edited.ckpt")
    with pytest.raises(
        CheckpointError, match=r"refused, its weights do not match its recorded weights_sha256 \(corrupted or edited\)"
    ):
        load_network(tmp_path / "edited.ckpt", ("pick_fcn",))


def test_the_weights_hash_covers_names_dtypes_shapes_and_bytes():
    from train.checkpoints import weights_sha256

    base = {"a": torch.arange(6, dtype=torch.float32).reshape(2, 3), "b": torch.ones(2, dtype=torch.bfloat16)}
    same = weights_sha256({k: base[k].clone() for k in reversed(list(base))})
    assert weights_sha256(base) == same
    for other in (
        {**base, "c": torch.zeros(1)},
        {"a2": base["a"], "b": base["b"]},
        {**base, "a": base["a"].double()},
        {**base, "a": base["a"].reshape(3, 2)},
        {**base, "a": base["a"] + 1},
    ):
        assert weights_sha256(other) != same


def test_a_real_checkpoint_records_its_provenance_loads_and_acts(pick_ckpt, labelled_dataset, cell):
    from train.checkpoints import provenance
    from train.learned_policies import LP0AP1Policy, load_network

    manifest = json.loads((labelled_dataset / "manifest.json").read_text())
    meta = torch.load(pick_ckpt, map_location="cpu", weights_only=True)["foldcell"]
    assert (
        set(meta) == {"model", "net", "resolution", "crop", "dataset", "weights_sha256"}
        and "_target_" not in meta["net"]
    )
    assert meta["dataset"] == {
        "path": str(labelled_dataset.resolve()),
        "manifest_sha256": manifest["manifest_sha256"],
        "splits": manifest.get("splits"),
    }
    facts = provenance(pick_ckpt)
    assert facts == {
        "weights_sha256": meta["weights_sha256"],
        "dataset_sha256": manifest["manifest_sha256"],
        "splits": manifest.get("splits"),
        "file_sha256": hashlib.sha256(pick_ckpt.read_bytes()).hexdigest(),
    }
    net, loaded = load_network(pick_ckpt, ("pick_fcn",))
    assert type(net).__name__ == "HeatmapFCN" and loaded["resolution"] == 64 and not net.training

    rng = np.random.default_rng(0)
    cell.reset()
    primitives.crumple(cell, rng, cfg=primitives.PrimitiveConfig(crumple_drops=2))
    obs = cell.observe()
    policy = LP0AP1Policy.for_cell(cell, ckpt=str(pick_ckpt), recenter=False, recovery=False)
    policy.reset(rng)
    action = policy.act(obs)
    assert action.primitive == "flatten" and action.pick_px is not None

    r = run("train", "inspect", pick_ckpt)
    assert r.returncode == 0, r.stderr
    out = dict(line.split(None, 1) for line in r.stdout.splitlines() if line and not line.startswith(" "))
    assert (
        out["model"] == "pick_fcn"
        and out["weights_sha256"] == facts["weights_sha256"]
        and out["file_sha256"] == facts["file_sha256"]
    )
    assert (
        manifest["manifest_sha256"] in r.stdout
        and str(labelled_dataset.resolve()) in r.stdout
        and "best val_loss" in r.stdout
    )


def test_a_checkpoint_from_before_provenance_still_loads_with_provenance_unknown(real_state, tmp_path):
    from train.checkpoints import provenance
    from train.learned_policies import load_network

    old = {k: real_state["foldcell"][k] for k in ("model", "resolution", "crop")}
    old["net"] = {
        "_target_": "train.models.HeatmapFCN",
        **real_state["foldcell"]["net"],
    }  # how checkpoints used to name their class
    ckpt = crafted(tmp_path / "old.ckpt", real_state, old)
    net, _ = load_network(ckpt, ("pick_fcn",))
    assert type(net).__name__ == "HeatmapFCN"
    facts = provenance(ckpt)
    assert facts["dataset_sha256"] is None and facts["splits"] is None
    assert facts["weights_sha256"] == real_state["foldcell"]["weights_sha256"]  # computed from the same weights
    r = run("train", "inspect", ckpt)
    assert (
        r.returncode == 0 and "unknown (not recorded)" in r.stdout and "(computed: the file records none)" in r.stdout
    )


def test_a_resume_from_a_crafted_last_checkpoint_is_refused_before_lightning_reads_it(
    pick_ckpt, labelled_dataset, real_state, tmp_path
):
    marker = tmp_path / "MARKER"
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    for name in ("config.yaml", "dataset.json"):  # a stopped run of this very config
        shutil.copy(pick_ckpt.parent.parent / name, run_dir / name)
    crafted(
        run_dir / "checkpoints" / "last.ckpt",
        real_state,
        {**real_state["foldcell"], "note": RunsAShellCommand(f"touch {marker}")},
    )
    r = run(
        "train",
        *QUICK,
        f"data.path={labelled_dataset}",
        "trainer.max_epochs=1",
        "data.val_fraction=0.3",
        f"hydra.run.dir={run_dir}",
    )
    errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert errors == [
        f"error: cannot resume: ckpt={run_dir / 'checkpoints' / 'last.ckpt'}: refused, "
        "it holds code (pickle global os.system)"
    ]
    assert not marker.exists() and not (run_dir / "metrics.json").exists()


def test_a_dagger_round_retrains_when_its_data_or_config_changed_and_reuses_an_unchanged_run(
    labelled_dataset, tmp_path, capsys
):
    from hydra.core.global_hydra import GlobalHydra

    from datasets.labels import label_with_oracle
    from train.run import train_round

    GlobalHydra.instance().clear()
    dataset = tmp_path / "ds-r0"
    shutil.copytree(labelled_dataset, dataset)
    out_root = tmp_path / "train"
    overrides = [*QUICK, "trainer.max_epochs=1", "data.val_fraction=0.3"]

    first = Path(train_round(dataset, overrides, out_root=out_root))
    assert first == out_root / "ds-r0" / "checkpoints" / "best.ckpt"
    recorded = json.loads((out_root / "ds-r0" / "metrics.json").read_text())["dataset"]
    assert recorded["manifest_sha256"] == json.loads((dataset / "manifest.json").read_text())["manifest_sha256"]
    stamp = first.stat().st_mtime_ns
    capsys.readouterr()

    assert Path(train_round(dataset, overrides, out_root=out_root)) == first  # unchanged: reused, not trained again
    assert first.stat().st_mtime_ns == stamp and "retraining" not in capsys.readouterr().out

    before = recorded["manifest_sha256"]
    label_with_oracle(dataset, labeler="oracle_aep")  # new labels: a new manifest hash
    assert json.loads((dataset / "manifest.json").read_text())["manifest_sha256"] != before
    capsys.readouterr()
    again = Path(train_round(dataset, overrides, out_root=out_root))
    said = [line for line in capsys.readouterr().out.splitlines() if "retraining" in line]
    assert len(said) == 1 and f"{dataset.resolve()} changed since it trained (manifest {before[:12]} ->" in said[0], (
        said
    )
    stale = list(out_root.glob("stale-*/ds-r0"))
    assert len(stale) == 1 and (stale[0] / "checkpoints" / "best.ckpt").is_file()  # moved aside whole, not deleted
    assert again == first and again.is_file()
    assert json.loads((out_root / "ds-r0" / "dataset.json").read_text())["manifest_sha256"] != before

    capsys.readouterr()
    train_round(dataset, [*overrides, "optimizer.lr=3e-4"], out_root=out_root)
    said = [line for line in capsys.readouterr().out.splitlines() if "retraining" in line]
    assert len(said) == 1 and "its config.yaml is of another training config" in said[0]
    assert len(list(out_root.glob("stale-*/ds-r0"))) == 2
