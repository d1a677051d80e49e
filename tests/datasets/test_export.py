"""LeRobot v3.0 export of a real dataset built from sim logs; checked with pyarrow only (no lerobot)."""

import json
import shutil

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from collect.cell.primitives import PRIMITIVES
from datasets import schema as S
from datasets.build import build, write_manifest
from datasets.export_lerobot import export_lerobot

REQUIRED = {
    "timestamp": pa.float32(),
    "frame_index": pa.int64(),
    "episode_index": pa.int64(),
    "index": pa.int64(),
    "task_index": pa.int64(),
}
RGB, DEPTH = "observation.images.overhead", "observation.images.depth"
IMAGE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


@pytest.fixture(scope="module")
def ds(run_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("ds") / "ds"
    build([run_dir], d, ["test"])
    return d


@pytest.fixture(scope="module")
def lr(ds, tmp_path_factory):
    """The export with depth, and what it returned."""
    out = tmp_path_factory.mktemp("lr") / "lr"
    return out, export_lerobot(ds, out, fps=2, depth=True)


def transitions(ds):
    """The foldcell rows in export order: episodes by episode_id, steps in order."""
    eps = sorted(pq.read_table(ds / S.EPISODES_FILE).to_pylist(), key=lambda e: e["episode_id"])
    rows = []
    for e in eps:
        rows += sorted(
            pq.read_table(ds / S.TRANSITIONS_DIR / f"{e['episode_id']}.parquet").to_pylist(), key=lambda r: r["step"]
        )
    return eps, rows


def frames(out):
    return pa.concat_tables([pq.read_table(f) for f in sorted((out / "data").rglob("*.parquet"))]).to_pylist()


def test_layout_and_info(lr):
    out, r = lr
    assert r["episodes"] == 3 and r["frames"] == 7 and r["tasks"] == 1 and r["data_files"] == 1
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == [
        "README.md",
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
    ]
    assert not list(out.parent.glob(".*exporting*"))  # the temporary sibling is gone
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 2 and info["robot_type"]
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 7, 1)
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == 1000
    assert info["data_files_size_in_mb"] > 0 and info["video_files_size_in_mb"] > 0
    assert (
        info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet" and info["video_path"] is None
    )
    f = info["features"]
    assert list(f) == [RGB, DEPTH, "observation.state", "action", "next.reward", "next.done", *REQUIRED]
    assert f[RGB] == {"dtype": "image", "shape": [360, 640, 3], "names": ["height", "width", "channels"]}
    assert (
        f[DEPTH]["dtype"] == "image"
        and f[DEPTH]["shape"] == [360, 640, 1]
        and f[DEPTH]["info"] == {"is_depth_map": True, "depth_unit": "mm"}
    )
    assert f["action"] == {
        "dtype": "float32",
        "shape": [5],
        "names": ["pick_u", "pick_v", "place_u", "place_v", "primitive"],
    }
    assert (
        f["observation.state"]["dtype"] == "float32"
        and f["observation.state"]["shape"] == [6]
        and len(f["observation.state"]["names"]) == 6
    )
    assert f["next.done"] == {"dtype": "bool", "shape": [1], "names": None}
    for k, t in REQUIRED.items():
        assert f[k] == {"dtype": str(t.to_pandas_dtype().__name__), "shape": [1], "names": None}
    card = (out / "README.md").read_text()
    assert "license: apache-2.0" in card and "@inproceedings{" in card
    assert "Learning to Fold Real Garments with One Arm: A Case Study in Cloud-Based Robotics Research" in card
    assert "| rand | 5 | 3 | 7 |" in card and "crumple_drops" in card  # policy, seed, counts; the run's config


def test_data_columns_and_values(ds, lr):
    out, _ = lr
    f = pq.ParquetFile(out / "data/chunk-000/file-000.parquet")
    schema = f.schema_arrow
    for k, t in REQUIRED.items():
        assert schema.field(k).type == t, k
    assert schema.field(RGB).type == IMAGE and schema.field(DEPTH).type == IMAGE
    assert schema.field("action").type == pa.list_(pa.float32(), 5) and schema.field(
        "observation.state"
    ).type == pa.list_(pa.float32(), 6)
    assert schema.field("next.reward").type == pa.float32() and schema.field("next.done").type == pa.bool_()
    hf = json.loads(schema.metadata[b"huggingface"])["info"]["features"]  # what `datasets` decodes by
    assert (
        hf[RGB] == {"_type": "Image"}
        and hf["action"]["length"] == 5
        and hf["index"] == {"dtype": "int64", "_type": "Value"}
    )
    assert f.metadata.num_row_groups == 3  # one per episode

    eps, rows = transitions(ds)
    got = frames(out)
    assert [g["index"] for g in got] == list(range(7))
    assert [g["episode_index"] for g in got] == [i for i, e in enumerate(eps) for _ in range(e["transitions"])]
    prev_action = None
    for g, r in zip(got, rows, strict=True):
        assert g["frame_index"] == r["step"] and g["timestamp"] == pytest.approx(r["step"] / 2)
        a = [r["pick_u"], r["pick_v"], r["place_u"], r["place_v"], PRIMITIVES.index(r["primitive"])]
        assert g["action"] == pytest.approx(a)
        assert g["observation.state"][0] == pytest.approx(r["coverage_before"], abs=1e-6)
        if r["step"] == 0:
            assert g["observation.state"][1:] == [-1.0] * 5
        else:
            assert g["observation.state"][1:] == pytest.approx(prev_action)
        assert g["next.reward"] == pytest.approx(r["coverage_after"] - r["coverage_before"], abs=1e-6)
        assert g["next.done"] == (r["step"] == eps[g["episode_index"]]["transitions"] - 1)
        assert g["task_index"] == 0
        # Images: the log's PNG bytes themselves; depth decodes to the same millimetres.
        assert g[RGB]["bytes"] == r["obs_rgb"]
        d = cv2.imdecode(np.frombuffer(g[DEPTH]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and np.array_equal(d, np.frombuffer(r["obs_depth"], "<u2").reshape(360, 640))
        prev_action = a


def test_images_decode_as_lerobot_reads_them(ds, lr):
    """lerobot decodes image bytes with Pillow: RGB as 8-bit RGB, depth TIFF as 16-bit (mode I;16)."""
    Image = pytest.importorskip("PIL.Image")
    import io

    out, _ = lr
    g, r = frames(out)[0], transitions(ds)[1][0]
    rgb = Image.open(io.BytesIO(g[RGB]["bytes"]))
    assert rgb.mode == "RGB" and rgb.size == (640, 360)
    assert np.array_equal(
        np.asarray(rgb),
        cv2.cvtColor(cv2.imdecode(np.frombuffer(r["obs_rgb"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB),
    )
    depth = Image.open(io.BytesIO(g[DEPTH]["bytes"]))
    assert depth.mode == "I;16" and np.array_equal(
        np.asarray(depth), np.frombuffer(r["obs_depth"], "<u2").reshape(360, 640)
    )


def test_episodes_and_tasks(ds, lr):
    out, _ = lr
    eps, _ = transitions(ds)
    t = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet")
    for c in (
        "episode_index",
        "tasks",
        "length",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
        "meta/episodes/chunk_index",
        "meta/episodes/file_index",
    ):
        assert c in t.column_names, c
    assert t.schema.field("tasks").type == pa.list_(pa.string()) and t.schema.field("length").type == pa.int64()
    rows = t.to_pylist()
    start = 0
    for i, (row, e) in enumerate(zip(rows, eps, strict=True)):
        assert row["episode_index"] == i and row["length"] == e["transitions"]
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (start, start + e["transitions"])
        assert row["tasks"] == ["Flatten the crumpled T-shirt on the mat."]
        assert (
            row["foldcell/episode_id"] == e["episode_id"]
            and row["foldcell/seed"] == 5
            and row["foldcell/policy"] == "rand"
        )
        assert row["stats/action/count"] == [e["transitions"]] and np.shape(row[f"stats/{RGB}/mean"]) == (3, 1, 1)
        start += e["transitions"]
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.column_names == ["task_index", "task"] and tasks.to_pylist() == [
        {"task_index": 0, "task": "Flatten the crumpled T-shirt on the mat."}
    ]
    pandas = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas["index_columns"] == ["task"]  # pandas.read_parquet makes the task string the index, as lerobot needs


def test_stats(ds, lr):
    out, _ = lr
    stats = json.loads((out / "meta/stats.json").read_text())
    info = json.loads((out / "meta/info.json").read_text())
    assert set(stats) == set(info["features"])
    for key, s in stats.items():
        assert {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} <= set(s), key
        assert s["count"] == [7], key
        lo, hi = np.array(s["min"]), np.array(s["max"])
        for q in ("q01", "q10", "q50", "q90", "q99", "mean"):
            assert np.all(lo - 1e-9 <= np.array(s[q])) and np.all(np.array(s[q]) <= hi + 1e-9), (key, q)
    _, rows = transitions(ds)
    imgs = (
        np.stack(
            [
                cv2.cvtColor(cv2.imdecode(np.frombuffer(r["obs_rgb"], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                for r in rows
            ]
        ).astype(np.float64)
        / 255
    )
    s = stats[RGB]
    assert np.shape(s["mean"]) == (3, 1, 1) and 0 <= np.min(s["min"]) and np.max(s["max"]) <= 1
    assert np.ravel(s["mean"]) == pytest.approx(imgs.mean((0, 1, 2))) and np.ravel(s["std"]) == pytest.approx(
        imgs.std((0, 1, 2))
    )
    assert np.ravel(s["max"]) == pytest.approx(imgs.max((0, 1, 2)))
    depth = np.stack([np.frombuffer(r["obs_depth"], "<u2") for r in rows]).astype(np.float64)
    assert np.shape(stats[DEPTH]["mean"]) == (1, 1, 1) and np.ravel(stats[DEPTH]["mean"])[0] == pytest.approx(
        depth.mean()
    )  # millimetres
    act = np.array([[r["pick_u"], r["pick_v"], r["place_u"], r["place_v"], 0.0] for r in rows])
    assert stats["action"]["mean"] == pytest.approx(act.mean(0)) and stats["action"]["std"] == pytest.approx(act.std(0))
    assert stats["index"]["max"] == [6.0] and stats["next.done"]["mean"] == pytest.approx([3 / 7])


def test_default_export_is_rgb_only_and_deterministic(ds, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    export_lerobot(ds, a)
    (b).mkdir()  # an existing empty directory is fine
    export_lerobot(ds, b)
    info = json.loads((a / "meta/info.json").read_text())
    assert DEPTH not in info["features"] and info["fps"] == 1
    assert DEPTH not in pq.read_schema(a / "data/chunk-000/file-000.parquet").names
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert all((a / p).read_bytes() == (b / p).read_bytes() for p in files)


def test_refuses_to_overwrite(ds, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(S.DatasetError, match=r"already exists and is not empty; refusing to overwrite"):
        export_lerobot(ds, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary sibling left
    with pytest.raises(S.DatasetError, match="not a dataset"):
        export_lerobot(tmp_path / "out", tmp_path / "new")


def test_split_files_primitives_and_tasks(ds, tmp_path):
    """Small data files (one episode each); a fold (a second task) and a drop without a place point."""
    src = tmp_path / "ds"
    shutil.copytree(ds, src)
    eps, _ = transitions(src)
    e = next(e for e in eps if e["transitions"] == 3)
    f = src / S.TRANSITIONS_DIR / f"{e['episode_id']}.parquet"
    rows = sorted(pq.read_table(f).to_pylist(), key=lambda r: r["step"])
    rows[1]["primitive"] = "fold"
    rows[2].update(primitive="drop", place_u=None, place_v=None)
    pq.write_table(pa.Table.from_pylist(rows, schema=S.TRANSITIONS), f)
    # As a writer would: the changed file's content hash recorded (an export refuses a changed file).
    write_manifest(src, json.loads((src / S.MANIFEST_FILE).read_text()), changed=[f"{S.TRANSITIONS_DIR}/{f.name}"])
    out = tmp_path / "lr"
    r = export_lerobot(src, out, data_files_size_in_mb=0.01)
    assert r["data_files"] == 3 and r["tasks"] == 2
    meta = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for m in meta:
        t = pq.read_table(out / f"data/chunk-{m['data/chunk_index']:03d}/file-{m['data/file_index']:03d}.parquet")
        assert set(t.column("episode_index").to_pylist()) == {m["episode_index"]}
        assert t.column("index").to_pylist() == list(range(m["dataset_from_index"], m["dataset_to_index"]))
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pylist()
    assert [t["task"] for t in tasks] == ["Flatten the crumpled T-shirt on the mat.", "Fold the T-shirt."]
    i = eps.index(e)
    got = [g for g in frames(out) if g["episode_index"] == i]
    assert [g["task_index"] for g in got] == [0, 1, 0]
    assert meta[i]["tasks"] == ["Flatten the crumpled T-shirt on the mat.", "Fold the T-shirt."]
    assert got[1]["action"][4] == PRIMITIVES.index("fold")
    assert got[2]["action"][2:] == [-1.0, -1.0, PRIMITIVES.index("drop")]
    assert got[2]["observation.state"][1:] == got[1]["action"]


def test_cli(ds, tmp_path, capsys):
    from datasets.__main__ import main

    out = tmp_path / "cli"
    assert main(["export", str(ds), "--format", "lerobot", "--out", str(out), "--depth"]) == 0
    assert "3 episodes, 7 frames" in capsys.readouterr().out
    assert "observation.images.depth" in json.loads((out / "meta/info.json").read_text())["features"]
    assert main(["export", str(ds), "--format", "lerobot", "--out", str(out)]) == 1
    assert "refusing to overwrite" in capsys.readouterr().err
