"""`python -m datasets export DIR --format lerobot --out OUT`: a foldcell dataset -> LeRobot v3.0.

Written with pyarrow (and OpenCV for the depth TIFFs) only: foldcell never imports lerobot, which
needs Python >= 3.12 and pins its own torch/numpy. `LeRobotDataset(repo_id, root=OUT)` loads the
result as it is. The layout, column types and metadata follow what lerobot 0.6's own writer
(`LeRobotDataset.create` / `add_frame` / `save_episode`) produces for image features:

  meta/info.json                              codebase_version "v3.0", counts, features
  meta/stats.json                             per feature min/max/mean/std/count/q01..q99
  meta/tasks.parquet                          task strings as the pandas index, task_index column
  meta/episodes/chunk-000/file-000.parquet    one row per episode: frame ranges, file, per-episode stats
  data/chunk-CCC/file-FFF.parquet             one row per frame, one row group per episode
  README.md                                   the dataset card

Frames. One frame per executed action: frame t of an episode is (o_t, a_t) of foldcell step t,
with `next.reward` = coverage_after - coverage_before and `next.done` on the episode's last
frame. The final observation o_T (after the last action) is not a frame: it has no action, and a
padded action would be learned as a real one. Its images are in the foldcell dataset's next_rgb /
next_depth; its coverage is the last frame's coverage + next.reward. Episodes with no action are
left out.

Features (all float32 vectors; pixel coordinates are in the overhead image, u right, v down;
-1 stands for "none": a place point the primitive does not have, or no previous action):
  observation.images.overhead  image  (360, 640, 3)  the log's own RGB PNG bytes, not re-encoded
  observation.images.depth     image  (360, 640, 1)  only with depth=True (`--depth`): uint16 millimetres
                                                     as a deflate TIFF (LeRobot's depth-image convention;
                                                     info is_depth_map, depth_unit mm). Off by default:
                                                     lerobot's image policies (ACT, diffusion) feed every
                                                     image feature to an RGB backbone and fail on it.
  observation.state            (6,)  coverage (fraction of the flat shirt's 47,000 px, from the
                                     colour mask of o_t), then the previous action (pick_u, pick_v,
                                     place_u, place_v, primitive); -1 for all five at t = 0. The arm
                                     is stowed out of view with the gripper open at every
                                     observation, so the tool pose would be a constant.
  action                       (5,)  pick_u, pick_v, place_u, place_v (pixels), primitive (index in
                                     collect.cell.primitives.PRIMITIVES)
  next.reward                  (1,)  change in coverage (the Gym env's reward)
  next.done                    (1,)  bool
Timestamps are nominal, frame_index / fps (default fps 1: one primitive per "second"); the sim
clock is not used (a primitive takes 4-5 simulated seconds, not a fixed time).

Load the export with a Python whose sys.path does not hold this repository's root (not from
/work/main as the working directory, nor with foldcell installed in lerobot's environment):
foldcell's `datasets` package shadows Hugging Face's `datasets`, which lerobot imports.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from collect import __version__
from collect.cell.config import GarmentConfig
from collect.cell.primitives import PRIMITIVES, primitive_index
from collect.recording.files import file_sha256
from datasets import schema as S
from datasets.build import (
    clean_stale,
    load_manifest,
    lock_dataset,
    output_path,
    write_error,
)

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "foldcell_sim"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QKEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
NONE = -1.0  # "no such point / no previous action"

RGB_KEY = "observation.images.overhead"
DEPTH_KEY = "observation.images.depth"
ACTION_NAMES = ["pick_u", "pick_v", "place_u", "place_v", "primitive"]
STATE_NAMES = ["coverage", "prev_pick_u", "prev_pick_v", "prev_place_u", "prev_place_v", "prev_primitive"]
TASK_FLATTEN = "Flatten the crumpled T-shirt on the mat."
TASK_FOLD = "Fold the T-shirt."
DEPTH_TIFF_PARAMS = [cv2.IMWRITE_TIFF_COMPRESSION, 8]  # Adobe deflate; Pillow reads it as mode I;16

DEFAULT_FEATURES = {  # lerobot.utils.constants.DEFAULT_FEATURES
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def task_of(primitive: str) -> str:
    return TASK_FOLD if primitive == "fold" else TASK_FLATTEN


def features(height: int, width: int, depth: bool) -> dict:
    f = {RGB_KEY: {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]}}
    if depth:
        f[DEPTH_KEY] = {
            "dtype": "image",
            "shape": [height, width, 1],
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, "depth_unit": "mm"},
        }
    f["observation.state"] = {"dtype": "float32", "shape": [len(STATE_NAMES)], "names": STATE_NAMES}
    f["action"] = {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": ACTION_NAMES}
    f["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
    f["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    return {**f, **DEFAULT_FEATURES}


def arrow_schema(feats: dict) -> pa.Schema:
    """The data files' schema, as `datasets.Features` of the LeRobot features gives it, with its metadata."""
    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    fields, hf = [], {}
    for key, ft in feats.items():
        if ft["dtype"] == "image":
            fields.append(pa.field(key, image))
            hf[key] = {"_type": "Image"}
        elif ft["shape"] == [1]:
            fields.append(pa.field(key, pa.from_numpy_dtype(np.dtype(ft["dtype"]))))
            hf[key] = {"dtype": ft["dtype"], "_type": "Value"}
        else:
            fields.append(pa.field(key, pa.list_(pa.from_numpy_dtype(np.dtype(ft["dtype"])), ft["shape"][0])))
            hf[key] = {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": ft["shape"][0], "_type": "List"}
    return pa.schema(fields, metadata={"huggingface": json.dumps({"info": {"features": hf}})})


# ---- statistics ------------------------------------------------------------------------------


def _vector_stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    s = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([len(x)])}
    for k, q in zip(QKEYS, QUANTILES):
        s[k] = np.quantile(x, q, axis=0)
    return s


def _histogram_stats(hist: np.ndarray, frames: int, scale: float) -> dict:
    """Per-channel stats of integer pixel values from their (channels, values) histogram, shaped (C, 1, 1)."""
    values = np.arange(hist.shape[1], dtype=np.float64)
    n = hist.sum(1)
    mean = (hist * values).sum(1) / n
    var = (hist * (values - mean[:, None]) ** 2).sum(1) / n
    cdf = np.cumsum(hist, 1)
    nz = hist > 0
    s = {
        "min": np.argmax(nz, 1).astype(np.float64),
        "max": (hist.shape[1] - 1 - np.argmax(nz[:, ::-1], 1)).astype(np.float64),
        "mean": mean,
        "std": np.sqrt(var),
    }
    for k, q in zip(QKEYS, QUANTILES):
        s[k] = np.array([np.searchsorted(c, q * c[-1]) for c in cdf], dtype=np.float64)
    s = {k: (v / scale).reshape(-1, 1, 1) for k, v in s.items()}
    s["count"] = np.array([frames])
    return s


def _jsonable(stats: dict) -> dict:
    return {key: {k: np.asarray(v).tolist() for k, v in s.items()} for key, s in stats.items()}


# ---- rows ------------------------------------------------------------------------------------


def _px(v) -> float:
    return NONE if v is None else float(v)


def _rgb(png: bytes, h: int, w: int, where: str) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.shape != (h, w, 3) or img.dtype != np.uint8:
        got = None if img is None else (img.shape, str(img.dtype))
        raise S.DatasetError(f"{where}: obs_rgb is not an 8-bit RGB PNG of {h}x{w} (got {got})")
    return img[:, :, ::-1]  # OpenCV decodes to BGR


def _depth_tiff(raw: bytes, h: int, w: int, where: str) -> tuple[bytes, np.ndarray]:
    if len(raw) != 2 * h * w:
        raise S.DatasetError(f"{where}: obs_depth has {len(raw)} bytes, expected {2 * h * w} (uint16 {h}x{w})")
    d = np.frombuffer(raw, "<u2").reshape(h, w)
    ok, buf = cv2.imencode(".tiff", d, DEPTH_TIFF_PARAMS)
    if not ok:
        raise S.DatasetError(f"{where}: could not encode the depth image as TIFF")
    return buf.tobytes(), d


def _episode_rows(ep: dict, rows: list[dict], ep_index: int, start: int, fps: int, task_index: dict, depth: bool):
    """The data columns of one episode, its per-episode stats, its tasks and its data bytes."""
    rows = sorted(rows, key=lambda r: r["step"])
    n = len(rows)
    cols = {k: [] for k in ("rgb", "depth", "state", "action", "reward", "done", "task")}
    hist_rgb = np.zeros((3, 256), np.int64)
    hist_depth = np.zeros((1, 65536), np.int64)
    prev = [NONE] * 5
    nbytes = 0
    for t, r in enumerate(rows):
        where = f"episode {ep['episode_id']} step {r['step']}"
        if r["step"] != t:
            raise S.DatasetError(f"{where}: steps of the episode are not 0..{n - 1}")
        h, w = r["height"], r["width"]
        rgb = _rgb(r["obs_rgb"], h, w, where)
        for c in range(3):
            hist_rgb[c] += np.bincount(rgb[:, :, c].ravel(), minlength=256)
        cols["rgb"].append({"bytes": r["obs_rgb"], "path": f"frame-{t:06d}.png"})
        nbytes += len(r["obs_rgb"])
        if depth:
            tiff, d = _depth_tiff(r["obs_depth"], h, w, where)
            hist_depth[0] += np.bincount(d.ravel(), minlength=65536)
            cols["depth"].append({"bytes": tiff, "path": f"frame-{t:06d}.tiff"})
            nbytes += len(tiff)
        if r["primitive"] not in PRIMITIVES:
            raise S.DatasetError(f"{where}: unknown primitive {r['primitive']!r}; expected one of {list(PRIMITIVES)}")
        action = [
            _px(r["pick_u"]),
            _px(r["pick_v"]),
            _px(r["place_u"]),
            _px(r["place_v"]),
            float(primitive_index(r["primitive"])),
        ]
        cols["state"].append([float(r["coverage_before"]), *prev])
        cols["action"].append(action)
        cols["reward"].append(float(r["coverage_after"] - r["coverage_before"]))
        cols["done"].append(t == n - 1)
        cols["task"].append(task_index.setdefault(task_of(r["primitive"]), len(task_index)))
        prev = action
    data = {
        RGB_KEY: cols["rgb"],
        **({DEPTH_KEY: cols["depth"]} if depth else {}),
        "observation.state": np.asarray(cols["state"], np.float32),
        "action": np.asarray(cols["action"], np.float32),
        "next.reward": np.asarray(cols["reward"], np.float32),
        "next.done": np.asarray(cols["done"], bool),
        "timestamp": (np.arange(n) / fps).astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, ep_index, np.int64),
        "index": np.arange(start, start + n, dtype=np.int64),
        "task_index": np.asarray(cols["task"], np.int64),
    }
    stats = {RGB_KEY: _histogram_stats(hist_rgb, n, 255.0)}
    if depth:
        stats[DEPTH_KEY] = _histogram_stats(hist_depth, n, 1.0)
    for k, v in data.items():
        if k not in stats:
            stats[k] = _vector_stats(v)
    hists = {RGB_KEY: hist_rgb, **({DEPTH_KEY: hist_depth} if depth else {})}
    return data, stats, hists, sorted(set(cols["task"])), nbytes + 64 * n


def _table(data: dict, schema: pa.Schema) -> pa.Table:
    arrays = []
    for field in schema:
        v = data[field.name]
        if pa.types.is_fixed_size_list(field.type):
            arrays.append(
                pa.FixedSizeListArray.from_arrays(pa.array(v.ravel(), field.type.value_type), field.type.list_size)
            )
        else:
            arrays.append(pa.array(v, field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


# ---- the export ------------------------------------------------------------------------------


def _columns(depth: bool) -> list[str]:
    cols = [
        "step",
        "primitive",
        "obs_rgb",
        "height",
        "width",
        "pick_u",
        "pick_v",
        "place_u",
        "place_v",
        "coverage_before",
        "coverage_after",
    ]
    return cols + ["obs_depth"] if depth else cols


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise S.DatasetError(
            f"{out}: already exists and is not empty; refusing to overwrite it (remove it, or choose another --out)"
        )
    parent = next((p for p in out.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise S.DatasetError(f"--out {out}: cannot be created: {parent} is not a directory")


def verify_files(dataset_dir: Path, manifest: dict, files: list[str]) -> None:
    """Refuse files whose content differs from the sha256 the manifest records (a dataset
    written before foldcell recorded them is read as it is)."""
    recorded = manifest.get(S.MANIFEST_FILES)
    if recorded is None:
        return
    for rel in files:
        path = dataset_dir / rel
        if rel not in recorded:
            raise S.DatasetError(
                f"{path}: not listed in {dataset_dir / S.MANIFEST_FILE}; "
                f"check the dataset with `python -m datasets validate {dataset_dir}`"
            )
        if not path.is_file():
            raise S.DatasetError(f"{path}: missing; check the dataset with `python -m datasets validate {dataset_dir}`")
        if file_sha256(path) != recorded[rel]:
            raise S.DatasetError(
                f"{path}: content differs from its sha256 in {S.MANIFEST_FILE} (corrupted or modified); "
                f"check the dataset with `python -m datasets validate {dataset_dir}`"
            )


def export_lerobot(
    dataset_dir: Path,
    out: Path,
    fps: int = 1,
    depth: bool = False,
    repo_id: str = "foldcell/tshirt-flattening",
    data_files_size_in_mb: float = DATA_FILES_SIZE_IN_MB,
) -> dict:
    """Write the foldcell dataset at `dataset_dir` as a LeRobot v3.0 dataset at `out` (new or empty).

    A data file holds whole episodes; a new one starts when the next episode would take it past
    `data_files_size_in_mb` (lerobot's default, 100), as lerobot's writer does. `repo_id` only
    names the dataset in the card's loading example.
    """
    dataset_dir, out = Path(dataset_dir), Path(out)
    if not (dataset_dir / S.MANIFEST_FILE).exists():
        raise S.DatasetError(f"{dataset_dir}: not a dataset (no {S.MANIFEST_FILE})")
    load_manifest(dataset_dir)
    if not isinstance(fps, int) or isinstance(fps, bool) or fps <= 0:
        raise S.DatasetError(f"fps={fps!r}: expected a positive integer")
    out = output_path(out)
    _check_out(out)  # before anything is written
    # The export's own output for writing, and the dataset for reading: no writer changes it meanwhile.
    with lock_dataset(out), lock_dataset(dataset_dir.resolve(), shared=True):
        _check_out(out)
        clean_stale(out)
        _check_out(out)
        try:
            return _export(dataset_dir, out, fps, depth, repo_id, data_files_size_in_mb)
        except OSError as err:
            raise S.DatasetError(write_error(err, out)) from err


def _export(dataset_dir: Path, out: Path, fps: int, depth: bool, repo_id: str, data_files_size_in_mb: float) -> dict:
    manifest = load_manifest(dataset_dir)
    verify_files(dataset_dir, manifest, [S.EPISODES_FILE])
    episodes = sorted(S.read_table(dataset_dir / S.EPISODES_FILE).to_pylist(), key=lambda e: e["episode_id"])
    skipped = [e["episode_id"] for e in episodes if not e["transitions"]]
    episodes = [e for e in episodes if e["transitions"]]
    if not episodes:
        raise S.DatasetError(f"{dataset_dir}: no transitions to export")
    sizes = {(e["height"], e["width"]) for e in episodes}
    if len(sizes) != 1:
        raise S.DatasetError(
            f"{dataset_dir}: episodes have different image sizes {sorted(sizes)}; LeRobot needs one shape per feature"
        )
    ((height, width),) = sizes

    feats = features(height, width, depth)
    schema = arrow_schema(feats)
    compression = {f.name: ("NONE" if feats[f.name]["dtype"] == "image" else "SNAPPY") for f in schema}
    verify_files(dataset_dir, manifest, [f"{S.TRANSITIONS_DIR}/{e['episode_id']}.parquet" for e in episodes])
    tmp = out.with_name(f".{out.name}.exporting-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        (tmp / "meta").mkdir(parents=True)
        task_index: dict[str, int] = {}
        ep_rows, hists, vectors = [], {}, {}
        chunk, file, file_bytes, writer = 0, 0, 0, None
        frames = 0
        limit = data_files_size_in_mb * 1024 * 1024
        for i, ep in enumerate(episodes):
            rows = S.read_table(
                dataset_dir / S.TRANSITIONS_DIR / f"{ep['episode_id']}.parquet", columns=_columns(depth)
            ).to_pylist()
            if len(rows) != ep["transitions"]:
                raise S.DatasetError(
                    f"{dataset_dir}: episode {ep['episode_id']} has {len(rows)} rows, "
                    f"episodes.parquet says {ep['transitions']}"
                )
            data, stats, h, tasks, nbytes = _episode_rows(ep, rows, i, frames, fps, task_index, depth)
            if writer is not None and file_bytes + nbytes > limit:
                writer.close()
                writer, file_bytes = None, 0
                chunk, file = (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)
            if writer is None:
                path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file)
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, schema, compression=compression, use_dictionary=False)
            writer.write_table(_table(data, schema))  # one row group per episode, as lerobot writes
            file_bytes += nbytes
            n = len(rows)
            ep_rows.append(
                {
                    "episode_index": i,
                    "tasks": [t for t, j in sorted(task_index.items(), key=lambda kv: kv[1]) if j in tasks],
                    "length": n,
                    "data/chunk_index": chunk,
                    "data/file_index": file,
                    "dataset_from_index": frames,
                    "dataset_to_index": frames + n,
                    **{f"stats/{k}/{s}": np.asarray(v).tolist() for k, st in stats.items() for s, v in st.items()},
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "foldcell/episode_id": ep["episode_id"],
                    "foldcell/policy": ep["policy"],
                    "foldcell/seed": ep["seed"],
                    "foldcell/log_episode_index": ep["episode_index"],
                    "foldcell/ended": ep["ended"],
                    "foldcell/coverage_start": ep["coverage_start"],
                    "foldcell/coverage_final": ep["coverage_final"],
                }
            )
            for k, v in h.items():
                hists[k] = hists[k] + v if k in hists else v
            for k, v in data.items():
                if feats[k]["dtype"] != "image":
                    vectors.setdefault(k, []).append(np.asarray(v).reshape(n, -1))
            frames += n
        writer.close()

        # Dataset stats: exact over all frames (images from the summed pixel histograms).
        stats = {RGB_KEY: _histogram_stats(hists[RGB_KEY], frames, 255.0)}
        if depth:
            stats[DEPTH_KEY] = _histogram_stats(hists[DEPTH_KEY], frames, 1.0)
        for key in feats:
            if key not in stats:
                stats[key] = _vector_stats(np.concatenate(vectors[key]))
        (tmp / "meta" / "stats.json").write_text(json.dumps(_jsonable(stats), indent=4))

        (tmp / EPISODES_PATH).parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), tmp / EPISODES_PATH, compression="snappy")
        _write_tasks(tmp, task_index)
        info = {
            "codebase_version": CODEBASE_VERSION,
            "fps": fps,
            "features": feats,
            "total_episodes": len(episodes),
            "total_frames": frames,
            "total_tasks": len(task_index),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": data_files_size_in_mb,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "data_path": DATA_PATH,
            "video_path": None,
            "robot_type": ROBOT_TYPE,
            "splits": {"train": f"0:{len(episodes)}"},
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        (tmp / "README.md").write_text(
            dataset_card(dataset_dir, manifest, episodes, info, task_index, skipped, repo_id)
        )
        _check_out(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out)  # rename(2) replaces an empty directory at `out` atomically
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "out": str(out),
        "episodes": len(episodes),
        "frames": frames,
        "tasks": len(task_index),
        "data_files": len(list((out / "data").rglob("*.parquet"))),
        "skipped_empty_episodes": len(skipped),
    }


def _write_tasks(root: Path, task_index: dict[str, int]) -> None:
    """meta/tasks.parquet as pandas writes a frame indexed by "task": lerobot reads it with pandas."""
    tasks = sorted(task_index, key=task_index.get)
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    schema = pa.schema(
        [("task_index", pa.int64()), ("task", pa.string())], metadata={"pandas": json.dumps(pandas_meta)}
    )
    table = pa.table({"task_index": [task_index[t] for t in tasks], "task": tasks}, schema=schema)
    pq.write_table(table, root / "meta" / "tasks.parquet")


# ---- the dataset card ------------------------------------------------------------------------

CITATION = """@inproceedings{hoque2022cloudfolding,
  title     = {Learning to Fold Real Garments with One Arm: A Case Study in Cloud-Based Robotics Research},
  author    = {Hoque, Ryan and Shivakumar, Kaushik and Aeron, Shrey and Deza, Gabriel and Ganapathi, Aditya and
               Wong, Adrian and Lee, Johnny and Zeng, Andy and Vanhoucke, Vincent and Goldberg, Ken},
  booktitle = {IEEE/RSJ International Conference on Intelligent Robots and Systems (IROS)},
  year      = {2022}
}"""

FEATURE_TEXT = {
    RGB_KEY: "overhead RGB camera, o_t (the log's PNG, not re-encoded)",
    DEPTH_KEY: "overhead depth, o_t, uint16 millimetres (deflate TIFF; loads as float32 (1, H, W) in mm)",
    "observation.state": "coverage of o_t (fraction of the flat shirt's 47,000 px), "
    "then the previous action (-1 x 5 at t = 0)",
    "action": "pick and place pixels (u right, v down; -1 = none) and the primitive's index",
    "next.reward": "coverage after the action minus coverage before",
    "next.done": "true on the episode's last frame",
    "timestamp": "frame_index / fps (nominal)",
    "frame_index": "step t within the episode",
    "episode_index": "episode, 0.. in foldcell episode_id order",
    "index": "frame, 0.. over the dataset",
    "task_index": "row of meta/tasks.parquet",
}


def _runs(manifest: dict) -> list[dict]:
    """The run.json of each run directory the source logs came from, where it is still there."""
    runs, seen = [], set()
    for s in manifest.get("sources", []):
        path = Path(s["path"]).parent.parent / "run.json"
        if path in seen:
            continue
        seen.add(path)
        try:
            runs.append({"path": str(path.parent), **json.loads(path.read_text())})
        except (OSError, ValueError):
            pass
    return runs


def _garment_words(g: dict) -> str:
    """The logged garment: its family and the sizes it reads (a default where the log left one
    out), or its mesh file. Logs made before families were are the T-shirt."""
    family = g.get("family") or "tshirt"
    if family == "mesh":
        return f"garment from the mesh file {g.get('mesh_path')}"
    sizes = GarmentConfig.FAMILY_SIZES.get(family, {})
    words = ", ".join(
        f"{name.replace('_', ' ')} {default if g.get(name) is None else g.get(name)} m"
        for name, (_, _, default) in sizes.items()
    )
    return f"garment {family}" + (f" ({words})" if words else "")


def _cell_line(cell: dict) -> str:
    g, cam, ws, tool = cell.get("garment", {}), cell.get("camera", {}), cell.get("workspace", {}), cell.get("tool", {})
    return (
        f"cell: {cell.get('_target_', 'collect.cell.sim.SimCell')}; "
        f"{_garment_words(g)}, mesh spacing {g.get('spacing')} m, "
        f"mass {g.get('mass')} kg, colour {g.get('color')}; "
        f"workspace {ws.get('size_x')} x {ws.get('size_y')} m; camera {cam.get('width')}x{cam.get('height')}, "
        f"{cam.get('fovy')}° vertical field of view, {cam.get('distance')} m above the mat; "
        f"tool {tool.get('speed')} m/s, {tool.get('acceleration')} m/s²"
    )


def _run_lines(run: dict) -> list[str]:
    prim, pol = run.get("primitives", {}), run.get("policy", {})
    policy = {k: v for k, v in pol.items() if not k.startswith("_")}
    return [
        f"- run `{Path(run['path']).name}`: policy `{pol.get('_target_', '?')}` {json.dumps(policy, sort_keys=True)}, "
        f"N = {run.get('n')} transitions, seed {run.get('seed')}, a crumple (new episode) "
        f"every {run.get('episode_length')} actions, stop at flat: {run.get('stop_at_flat')}",
        f"  - {_cell_line(run.get('cell', {}))}",
        f"  - primitives: {json.dumps(prim, sort_keys=True)}",
    ]


def _logged_cells(episodes: list[dict]) -> list[dict]:
    """The distinct cell configs the episodes logged (episodes.parquet `cell`, JSON), where present."""
    cells = []
    for e in episodes:
        try:
            c = json.loads(e.get("cell") or "null")
        except ValueError:
            c = None
        if isinstance(c, dict) and c not in cells:
            cells.append(c)
    return cells


def dataset_card(
    dataset_dir: Path,
    manifest: dict,
    episodes: list[dict],
    info: dict,
    task_index: dict,
    skipped: list[str],
    repo_id: str,
) -> str:
    by = {}
    for e in episodes:
        k = (e["policy"], e["seed"])
        b = by.setdefault(k, {"episodes": 0, "frames": 0, "idx": []})
        b["episodes"] += 1
        b["frames"] += e["transitions"]
        b["idx"].append(e["episode_index"])
    cams = {(tuple(e["camera_K"] or ()), tuple(e["world_from_camera"] or ())) for e in episodes}
    runs = _runs(manifest)
    L = [
        "---",
        "license: apache-2.0",
        "task_categories:",
        "- robotics",
        "tags:",
        "- LeRobot",
        "- foldcell",
        "- cloth",
        "- garment",
        "- simulation",
        "- mujoco",
        "configs:",
        "- config_name: default",
        "  data_files: data/*/*.parquet",
        "---",
        "",
        "# foldcell: simulated T-shirt flattening (LeRobot v3.0)",
        "",
        "Top-down pick-and-place flattening of a crumpled T-shirt by one arm, in foldcell's MuJoCo workcell: a",
        'simulated reproduction of the cell of Hoque et al., "Learning to Fold Real Garments with One Arm: A Case',
        'Study in Cloud-Based Robotics Research" (IROS 2022). Everything here is simulated: the images are',
        "rendered, not photographs. Each episode starts from a crumple reset (the shirt grabbed near the centre,",
        "lifted and dropped); each frame is the overhead observation before one primitive (a pick-and-place",
        "given as a pick pixel and a place pixel) and that primitive.",
        "",
        f"Exported from a foldcell dataset (schema v{manifest.get('schema_version')}, `{dataset_dir.name}`) "
        f"by foldcell {__version__} "
        "with `python -m datasets export DIR --format lerobot --out OUT`, written without lerobot.",
        "",
        "## Counts",
        "",
        f"- {info['total_episodes']} episodes, {info['total_frames']} frames (one per executed action), "
        f"fps {info['fps']}",
        f"- {info['total_tasks']} task(s): "
        + ", ".join(f'{i} = "{t}"' for t, i in sorted(task_index.items(), key=lambda kv: kv[1])),
    ]
    if skipped:
        L.append(f"- {len(skipped)} episode(s) with no action left out: {', '.join(skipped)}")
    L += ["", "| policy | seed | episodes | frames | log episode indices |", "| --- | --- | --- | --- | --- |"]
    for (p, s), b in sorted(by.items()):
        idx = sorted(b["idx"])
        L.append(f"| {p} | {s} | {b['episodes']} | {b['frames']} | {idx[0]}..{idx[-1]} |")
    L += [
        "",
        "## How it was collected",
        "",
        "`python -m collect <policy> --n N --seed S --reset-every K` on the simulated cell (MuJoCo flex cloth,",
        "headless rendering); episode i of a run is seeded from (S, i) alone, so the run reproduces from its",
        "command. Policies (`conf/policy/*.yaml`) include `rand` (pick uniform on the garment mask, "
        "place uniform in the workspace), `aep`",
        "(analytic edge pull, with recentering and random recovery), `drop` (centre-of-mass drop).",
        "",
    ]
    if runs:
        for run in runs:
            L += _run_lines(run)
    else:
        L.append(
            "- The runs' `run.json` files were not found next to the source logs; "
            "the per-episode policy and seed are above."
        )
        L += [f"- {_cell_line(c)}" for c in _logged_cells(episodes)]
    for rd in manifest.get("rounds") or []:
        L.append(f"- DAgger round {rd.get('round')}: {json.dumps(rd, sort_keys=True)}")
    if manifest.get("counts", {}).get("labels"):
        L.append(
            f"- The foldcell dataset's {manifest['counts']['labels']} labels (pick points, keypoints, folds) "
            "are not part of this export."
        )
    L += [
        "",
        "## Features",
        "",
        "| feature | dtype | shape | what |",
        "| --- | --- | --- | --- |",
    ]
    for k, ft in info["features"].items():
        names = (
            f" names: {', '.join(ft['names'])}." if isinstance(ft.get("names"), list) and ft["dtype"] != "image" else ""
        )
        L.append(f"| `{k}` | {ft['dtype']} | {tuple(ft['shape'])} | {FEATURE_TEXT.get(k, '')}.{names} |")
    L += [
        "",
        "Conventions:",
        "",
        "- One frame per action: frame t is (o_t, a_t). The observation after an episode's last action is not a",
        "  frame (it has no action); its coverage is the last frame's coverage + `next.reward`.",
        "- Primitive indices: " + ", ".join(f"{i} = `{p}`" for i, p in enumerate(PRIMITIVES)) + ".",
        "  -1 marks a point the primitive does not have (a drop has no place pixel) "
        "and the missing previous action at t = 0.",
        "- Pixels are in the 640x360 overhead image (u right, v down). The robot's own state is not in",
        "  `observation.state`: the arm is stowed out of view with the gripper open at every observation, "
        "so it is constant.",
        "- Coverage is foldcell's perception (colour threshold: blue exceeds red), not privileged simulator state.",
        "- Timestamps are nominal (frame_index / fps); a primitive takes about 4-5 simulated seconds.",
        "- `meta/episodes` also carries `foldcell/*` columns (episode_id = the first 16 hex digits of the source",
        "  log's sha256, policy, seed, the log's episode index, how it ended, coverage at start and end).",
    ]
    if len(cams) == 1:
        ((K, T),) = cams
        L.append(
            f"- Camera (all episodes): intrinsics K = {list(K)} (3x3 row-major), "
            f"world_from_camera = {list(T)} (4x4 row-major)."
        )
    L += [
        "",
        "The foldcell dataset this came from also holds o_t+1, the world-frame pick and place points and the",
        "privileged simulator state (cloth vertices, keypoints) for each transition.",
        "",
        "## Loading",
        "",
        "```python",
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset",
        "",
        f'ds = LeRobotDataset("{repo_id}", root="path/to/this/directory")',
        "frame = ds[0]  # observation.images.overhead: float32 (3, 360, 640) in [0, 1]; task: the task string",
        "```",
        "",
        "## Licence",
        "",
        "Apache-2.0.",
        "",
        "## Citation",
        "",
        "```bibtex",
        CITATION,
        "```",
        "",
    ]
    return "\n".join(L)
