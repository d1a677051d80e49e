"""Real training runs on real (small) data from the sim: Hydra, Lightning, checkpoints, policies."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from collect.cell import primitives
from collect.compose import compose as compose_collect  # noqa: F401  (registers collect's configs)

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["model.net.backbone=resnet18", "data.resolution=64", "data.num_workers=0", "trainer.log_every_n_steps=1"]


def train(*overrides, multirun=False):
    flags = ["--multirun"] if multirun else []  # Hydra's flags go before the overrides
    return subprocess.run(
        [sys.executable, "-m", "train", *flags, *QUICK, *overrides],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )


@pytest.fixture(scope="module")
def pick_run(labelled_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("pick-run")
    r = train(
        f"data.path={labelled_dataset}",
        "trainer.max_epochs=3",
        "optimizer.lr=1e-3",
        "data.val_fraction=0.3",
        f"hydra.run.dir={out}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_a_run_writes_config_logs_best_checkpoint_and_metrics(pick_run):
    metrics = json.loads((pick_run / "metrics.json").read_text())
    assert metrics["model"] == "pick_fcn" and metrics["epochs"] == 3 and np.isfinite(metrics["val_pixel_error"])
    # the best checkpoint's per-label errors on the validation split, in pixels of the 320 crop
    assert metrics["best_val_pixel_error_n"] > 0 and 0 <= metrics["best_val_pixel_error_mean"] <= 320 * 2**0.5
    assert metrics["best_val_pixel_error_std"] >= 0
    # the floor to beat, over the same validation points: always the training split's mean pick
    assert (
        metrics["baseline_val_pixel_error_n"] == metrics["best_val_pixel_error_n"]
        and metrics["baseline_val_pixel_error_mean"] > 0
    )
    assert (pick_run / "checkpoints" / "best.ckpt").exists() and (pick_run / "config.yaml").exists()
    import csv

    rows = list(csv.DictReader(open(next(pick_run.glob("logs/*/metrics.csv")))))
    losses = [float(r["train_loss"]) for r in rows if r.get("train_loss")]
    assert len(losses) >= 3 and losses[-1] < losses[0]  # a few optimisation steps lower the loss


def test_checkpoint_to_policy_to_one_action_on_the_sim_cell(pick_run, cell):
    from train.learned_policies import LP0AP1Policy

    ckpt = str(pick_run / "checkpoints" / "best.ckpt")
    rng = np.random.default_rng(0)
    cell.reset()
    primitives.crumple(cell, rng, cfg=primitives.PrimitiveConfig(crumple_drops=2))
    obs = cell.observe()
    heat, m = LP0AP1Policy.for_cell(cell, ckpt=ckpt).heatmap(obs.rgb)
    # A threshold the briefly trained net's heatmap exceeds somewhere: the pick must come from it.
    policy = LP0AP1Policy.for_cell(
        cell, ckpt=ckpt, threshold=float(np.quantile(heat, 0.99)), recenter=False, recovery=False
    )
    policy.reset(rng)
    action = policy.act(obs)
    assert action.primitive == "flatten" and action.info["pick"] == "heatmap"
    u, v = action.info["heatmap_px"]  # the sampled heatmap pixel, before the move onto the garment
    assert heat[v, u] > policy.params.threshold
    result = primitives.run_primitive(cell, obs, action.primitive, action.pick_px, action.place_px, rng)
    assert np.isfinite(cell.vertices).all() and result.primitive in primitives.PRIMITIVES


def test_a_checkpoint_of_another_model_is_refused(pick_run):
    from train.learned_policies import CheckpointError, CRLPolicy

    with pytest.raises(CheckpointError, match=r"a 'pick_fcn' checkpoint; this policy needs one of \['crl'\]"):
        CRLPolicy({"ckpt": str(pick_run / "checkpoints" / "best.ckpt")})


def test_bad_inputs_fail_before_training(labelled_dataset, tmp_path):
    r = train(f"data.path={tmp_path / 'nope'}", f"hydra.run.dir={tmp_path / 'a'}")
    assert r.returncode == 1 and "not a dataset directory" in r.stderr
    r = train(f"data.path={labelled_dataset}", "model=fold_fcn", f"hydra.run.dir={tmp_path / 'b'}")
    assert r.returncode == 1 and "fold" in r.stderr and not (tmp_path / "b" / "checkpoints").exists()
    bad = tmp_path / "w.pth"
    torch.save({"not": torch.zeros(1)}, bad)
    r = train(f"data.path={labelled_dataset}", f"model.net.pretrained={bad}", f"hydra.run.dir={tmp_path / 'c'}")
    assert r.returncode != 0 and "not resnet18 ImageNet weights" in r.stderr


def test_a_sweep_of_two_runs_through_submitit_local(labelled_dataset, tmp_path):
    r = train(
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=15",
        f"data.path={labelled_dataset}",
        "trainer.max_epochs=1",
        "optimizer.lr=1e-3,1e-4",
        f"hydra.sweep.dir={tmp_path}",
        multirun=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    runs = sorted(p.parent for p in tmp_path.glob("*/metrics.json"))
    assert len(runs) == 2
    lrs = sorted(
        float(
            next(line for line in (p / "config.yaml").read_text().splitlines() if line.strip().startswith("lr:")).split(
                ":"
            )[1]
        )
        for p in runs
    )
    assert lrs == [1e-4, 1e-3]


def test_the_ddp_and_bf16_switches_run_here_on_two_cpu_processes(labelled_dataset, tmp_path):
    """trainer=ddp with the accelerator switched to CPU: two processes (gloo), bf16 autocast, one
    epoch, one metrics.json and a checkpoint a policy loads. (On GPUs the same config uses NCCL.)"""
    r = train(
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.max_epochs=1",
        f"data.path={labelled_dataset}",
        "data.val_fraction=0.3",
        f"hydra.run.dir={tmp_path}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["epochs"] == 1 and np.isfinite(metrics["best_val_pixel_error_mean"])
    cfg = (tmp_path / "config.yaml").read_text()
    assert "strategy: ddp" in cfg and "precision: bf16-mixed" in cfg
    from train.learned_policies import load_network

    net, meta = load_network(tmp_path / "checkpoints" / "best.ckpt", ("pick_fcn",))
    assert meta["resolution"] == 64


def test_an_experiment_sets_its_hyperparameters_and_the_command_line_still_wins():
    def job(*overrides):
        r = subprocess.run(
            [sys.executable, "-m", "train", "data.path=x", *overrides, "--cfg", "job"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        import yaml

        return yaml.safe_load(r.stdout)

    assert job()["data"]["batch_size"] == 4 and job()["model"]["name"] == "pick_fcn"
    idyn = job("experiment=idyn")
    assert idyn["data"]["batch_size"] == 16 and idyn["model"]["name"] == "idyn" and idyn["trainer"]["max_epochs"] == 100
    assert job("experiment=idyn", "data.batch_size=2")["data"]["batch_size"] == 2
