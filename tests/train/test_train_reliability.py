"""One-line refusals of `python -m train`, runs without validation episodes said as such, and runs
that resume after a kill (issue 11)."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from side_by_side import side_by_side

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["model.net.backbone=resnet18", "data.resolution=64", "data.num_workers=0", "trainer.log_every_n_steps=1"]
ENV = {**os.environ, "TQDM_DISABLE": "1"}


def train(*overrides):
    return subprocess.run(
        [sys.executable, "-m", "train", *QUICK, *map(str, overrides)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env=ENV,
    )


def error_line(stderr: str) -> str:
    """The run's one error line (Lightning's seed notice may precede it), and no traceback."""
    assert "Traceback" not in stderr and "HYDRA_FULL_ERROR" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, stderr
    return errors[0]


def test_bad_train_configs_are_refused_in_one_line_before_training(labelled_dataset, tmp_path):
    cases = [
        ((), 1, "error: data.path: missing; give the dataset directory"),
        ((f"data.path={labelled_dataset}", "optimizer.lr=-1"), 1, "error: optimizer.lr=-1: expected a number > 0"),
        (
            (f"data.path={labelled_dataset}", "data.resolution=0"),
            1,
            "error: data.resolution=0: expected an integer > 0 or null",
        ),
        (
            (f"data.path={labelled_dataset}", "data.resolution=-64"),
            1,
            "error: data.resolution=-64: expected an integer > 0 or null",
        ),
        (
            (f"data.path={labelled_dataset}", "optimzer.lr=1e-3"),
            2,
            "error: optimzer.lr: no such key in the train config",
        ),
        ((f"data.path={labelled_dataset}", "+foo=1"), 1, "error: unknown key(s) ['foo'] (from +key=value?)"),
        ((f"data.path={labelled_dataset}", "+data.shuffle=1"), 1, "error: data: unknown key(s) ['shuffle']"),
        (
            (f"data.path={labelled_dataset}", "model=nope"),
            2,
            "error: In 'train': Could not find 'model/nope'; Available options in 'model': crl, ",
        ),
    ]
    outs = [tmp_path / f"run-{i}" for i in range(len(cases))]
    results = side_by_side(lambda i: train(*cases[i][0], f"hydra.run.dir={outs[i]}"), range(len(cases)))
    for (overrides, code, message), out, r in zip(cases, outs, results):
        assert r.returncode == code, (overrides, r.stderr[-2000:])
        assert error_line(r.stderr).startswith(message), (overrides, r.stderr)
        assert not (out / "checkpoints").exists()


def test_a_split_without_validation_episodes_says_so_and_reports_no_validation_figures(labelled_dataset, tmp_path):
    r = train(
        f"data.path={labelled_dataset}", "data.val_fraction=0", "trainer.max_epochs=1", f"hydra.run.dir={tmp_path}"
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "trained without validation" in r.stdout
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["validation"] == "none" and metrics["val_samples"] == 0 and metrics["train_samples"] > 0
    assert not [k for k in metrics if "val" in k and k not in ("validation", "val_samples")], metrics
    assert Path(metrics["best_checkpoint"]).is_file()  # the last epoch's: a policy still loads it


def _weights(run: Path) -> dict:
    return torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]


def test_a_run_killed_after_an_epoch_resumes_and_ends_with_the_weights_of_one_that_never_stopped(
    labelled_dataset, tmp_path
):
    # Two loader workers: they prefetch the resumed epoch's first batches before any epoch hook runs.
    args = [f"data.path={labelled_dataset}", "trainer.max_epochs=3", "data.val_fraction=0.3", "data.num_workers=2"]
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    assert train(*args, f"hydra.run.dir={straight}").returncode == 0
    cmd = [sys.executable, "-m", "train", *QUICK, *args, f"hydra.run.dir={stopped}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = stopped / "checkpoints" / "last.ckpt"
    while not last.exists() and proc.poll() is None:  # written atomically at the end of each epoch
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    assert last.exists() and not (stopped / "metrics.json").exists()  # killed part way, after an epoch
    r = train(*args, f"hydra.run.dir={stopped}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"resuming {stopped}" in r.stdout
    a, b = _weights(straight), _weights(stopped)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert json.loads((stopped / "metrics.json").read_text())["epochs"] == 3
    for run in (straight, stopped):  # last.ckpt is the last epoch's, whichever epoch was best
        assert torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["epoch"] == 2

    # Another config into that directory is refused, and nothing there changes.
    before = last.read_bytes()
    r = train(*args, "optimizer.lr=5e-4", f"hydra.run.dir={stopped}")
    assert r.returncode == 1
    assert error_line(r.stderr).startswith(f"error: {stopped}: holds a training run of another config")
    assert last.read_bytes() == before


def test_last_ckpt_is_the_last_epoch_even_when_an_earlier_epoch_was_the_best(tmp_path):
    """Lightning's own save_last rewrites last.ckpt only in an epoch with a new best."""
    import lightning as L
    from torch.utils.data import DataLoader, TensorDataset

    from train.run import checkpoint_callbacks

    class WorseEachEpoch(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))

        def training_step(self, batch, i):
            return (self.w - batch[0]).pow(2).mean()

        def validation_step(self, batch, i):
            self.log("val_loss", float(self.current_epoch))  # the lowest in epoch 0

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    data = DataLoader(TensorDataset(torch.ones(4, 1)), batch_size=2)
    best, last = checkpoint_callbacks(tmp_path, validation=True)
    trainer = L.Trainer(
        max_epochs=3, callbacks=[best, last], logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    trainer.fit(WorseEachEpoch(), data, data)
    saved = {name: torch.load(tmp_path / f"{name}.ckpt", weights_only=False) for name in ("best", "last")}
    assert saved["best"]["epoch"] == 0 and saved["last"]["epoch"] == 2
    assert not torch.equal(saved["best"]["state_dict"]["w"], saved["last"]["state_dict"]["w"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.ckpt", "last.ckpt"]


def _relogged(src: Path, dst: Path, git_commit: str) -> None:
    """The log `src` rewritten with another recorded commit: the same episode, other file bytes."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = [(ch.id, m) for _, ch, m in reader.iter_messages(log_time_order=False)]
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="foldcell")
        sids = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()}
        cids = {
            i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
            for i, c in summary.channels.items()
        }
        w.add_metadata(metadata[0].name, {**metadata[0].metadata, "git_commit": git_commit})
        for cid, m in messages:
            w.add_message(cids[cid], m.log_time, m.data, m.publish_time, m.sequence)
        for record in metadata[1:]:
            w.add_metadata(record.name, record.metadata)
        w.finish()


def test_the_same_episodes_logged_at_another_commit_train_the_same_model(labelled_dataset, tmp_path):
    """Episodes are split and ordered by their content, not by their log's bytes: a dataset of the same
    episodes whose logs record another commit (so other episode ids, in another id order) trains the
    very same weights."""
    from datasets.build import build
    from datasets.labels import label_with_oracle

    run = labelled_dataset.parent / "run"
    logs = sorted((run / "episodes").glob("*.mcap"))
    manifest = json.loads((labelled_dataset / "manifest.json").read_text())
    by_id = sorted(manifest["sources"], key=lambda s: s["episode_id"])
    for n in range(100):  # a commit whose ids order the episodes the other way round
        other = tmp_path / f"run-{n}" / "episodes"
        other.mkdir(parents=True)
        shutil.copy(run / "run.json", other.parent / "run.json")
        for log in logs:
            _relogged(log, other / log.name, f"{n:040x}")
        ds = tmp_path / f"ds-{n}"
        build([other.parent], ds, ["test"])
        relogged = json.loads((ds / "manifest.json").read_text())["sources"]
        if [s["content_sha256"] for s in sorted(relogged, key=lambda s: s["episode_id"])] != [
            s["content_sha256"] for s in by_id
        ]:
            break
    else:
        raise AssertionError("no commit string reorders the episode ids")
    assert {s["episode_id"] for s in relogged}.isdisjoint(s["episode_id"] for s in by_id)
    assert sorted(s["content_sha256"] for s in relogged) == sorted(s["content_sha256"] for s in by_id)
    label_with_oracle(ds)
    args = ["trainer.max_epochs=1", "data.val_fraction=0.5", "data.augment=true"]
    first, second = tmp_path / "first", tmp_path / "second"
    assert train(f"data.path={labelled_dataset}", *args, f"hydra.run.dir={first}").returncode == 0
    r = train(f"data.path={ds}", *args, f"hydra.run.dir={second}")
    assert r.returncode == 0, r.stderr[-3000:]
    a, b = _weights(first), _weights(second)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    metrics = [json.loads((d / "metrics.json").read_text()) for d in (first, second)]
    assert metrics[0]["episodes_ordered_by"] == "content" and metrics[0]["val_samples"] > 0
    assert [m["val_loss"] for m in metrics] == [metrics[0]["val_loss"]] * 2
