"""The dataset contract (docs/dataset-format.md): tables, their columns, and the directory layout.

A dataset is a directory:
  transitions/<episode_id>.parquet   one row per (o_t, a_t, o_t+1); one file (one row group) per episode
  episodes.parquet                   one row per episode: source log, its hash, policy, camera, coverage
  labels/<name>.parquet              labels keyed by (episode_id, obs_index); never inside observations
  manifest.json                      schema version, sources with hashes, counts, the command
Images are stored as the log's encoded bytes (PNG for RGB, raw little-endian uint16 millimetres for
depth), never re-encoded; Parquet compression is off for the PNG columns (it gains nothing).
Observation k of an episode is o_t of step t = k and o_t+1 of step t = k - 1.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_VERSION = 1
TRANSITIONS_DIR = "transitions"
LABELS_DIR = "labels"
EPISODES_FILE = "episodes.parquet"
MANIFEST_FILE = "manifest.json"
MANIFEST_FILES = "files"  # manifest key: {path of every Parquet file, relative to the dataset: its sha256}
MANIFEST_SHA256 = "manifest_sha256"  # manifest key: sha256 of the manifest's own text without this key

# Value ranges `validate` checks (besides the schema, and every point on its image).
COVERAGE_RANGE = (
    0.0,
    1.2,
)  # coverage as a fraction of the flat shirt's pixels (a crumpled or tilted shirt stays well below 1.2)
DEPTH_RANGE_MM = (
    50,
    10_000,
)  # the depth sensor's range in millimetres (RealSense D415: up to 10 m); 0 means "no reading"

_f64, _i32, _str, _bin, _bool = pa.float64(), pa.int32(), pa.string(), pa.binary(), pa.bool_()

TRANSITIONS = pa.schema(
    [
        ("episode_id", _str),  # first 16 hex digits of the source log's sha256
        ("step", _i32),
        ("policy", _str),
        ("primitive", _str),
        ("obs_rgb", _bin),  # PNG
        ("next_rgb", _bin),
        ("obs_depth", _bin),  # uint16 mm, row-major, little-endian (foxglove 16UC1)
        ("next_depth", _bin),
        ("height", _i32),
        ("width", _i32),
        ("pick_u", _f64),
        ("pick_v", _f64),
        ("place_u", _f64),
        ("place_v", _f64),
        ("pick_x", _f64),
        ("pick_y", _f64),
        ("pick_z", _f64),
        ("place_x", _f64),
        ("place_y", _f64),
        ("place_z", _f64),
        ("coverage_before", _f64),
        ("coverage_after", _f64),
        ("coverage_before_px", _i32),
        ("coverage_after_px", _i32),
        ("true_coverage_before_px", _i32),
        ("true_coverage_after_px", _i32),
        ("grasped", _i32),
        ("sim_seconds", _f64),
        ("flags", pa.list_(_str)),
        # Privileged sim state of o_t and o_t+1 (null for a real cell): for labelling only.
        ("obs_vertices", _bin),  # float64 (n, 3), little-endian
        ("next_vertices", _bin),
        ("obs_keypoints_px", pa.list_(_f64)),  # 5 x (u, v) in collect.cell.garment.KEYPOINT_NAMES order
        ("next_keypoints_px", pa.list_(_f64)),
        ("obs_keypoints_visible", pa.list_(_bool)),
        ("next_keypoints_visible", pa.list_(_bool)),
    ]
)
UNCOMPRESSED_COLUMNS = ("obs_rgb", "next_rgb")

EPISODES = pa.schema(
    [
        ("episode_id", _str),
        ("source", _str),  # path of the log as given to build
        ("source_sha256", _str),
        ("episode_index", _i32),
        ("seed", pa.int64()),
        ("policy", _str),
        ("transitions", _i32),
        ("ended", _str),
        ("coverage_start", _f64),
        ("coverage_final", _f64),
        ("coverage_max", _f64),
        ("camera_K", pa.list_(_f64)),  # 3x3 row-major
        ("world_from_camera", pa.list_(_f64)),  # 4x4 row-major
        ("width", _i32),
        ("height", _i32),
        ("keypoint_vertex_ids", pa.list_(_i32)),
        ("cell", _str),  # the cell's config (JSON) as logged: rebuilds the garment for labelling
        (
            "perception",
            _str,
        ),  # how that cell's camera saw the garment (JSON GarmentPerception); "" before foldcell logged it
    ]
)

LABEL_KINDS = ("pick", "keypoint", "fold")
LABEL_SOURCES = ("oracle", "human", "policy")
LABELS = pa.schema(
    [
        ("episode_id", _str),
        ("obs_index", _i32),  # observation k of the episode
        ("kind", _str),  # pick | keypoint | fold
        ("u", _f64),  # pick point, keypoint, or fold pick
        ("v", _f64),
        ("u2", _f64),  # fold place (null otherwise)
        ("v2", _f64),
        ("keypoint_class", _i32),  # 0 collar, 1 sleeve, 2 base corner (null otherwise)
        ("keypoint_name", _str),
        ("visible", _bool),
        ("source", _str),  # oracle | human | policy
        ("labeler", _str),
        ("round", _i32),  # DAgger round (0 = initial demonstrations)
    ]
)


def point_in_image(u, v, width: int, height: int) -> bool:
    """A label point (continuous pixel coordinates, pixel centres at integers) lies on the image:
    -0.5 <= u < width - 0.5 and the same for v (pixel k covers [k - 0.5, k + 0.5))."""
    return (
        u is not None
        and v is not None
        and bool(np.isfinite(u) and np.isfinite(v))
        and -0.5 <= u < width - 0.5
        and -0.5 <= v < height - 0.5
    )


def image_range(width: int, height: int) -> str:
    return f"u in [-0.5, {width - 0.5}), v in [-0.5, {height - 0.5})"


# Not hashed into content_sha256: the log file's id, and the raw depth images, 94 % of an episode's
# bytes (with them, writing an episode's file took 1.8x as long; without, 1.06x: docs/benchmarks.md).
CONTENT_UNHASHED = ("episode_id", "obs_depth", "next_depth")
CONTENT_COLUMNS = [n for n in TRANSITIONS.names if n not in CONTENT_UNHASHED]  # what a content hash reads


def content_sha256(transitions: pa.Table) -> str:
    """sha256 of an episode's transitions, value by value, but for `CONTENT_UNHASHED`: what the
    episode holds, not which log file held it. The same episode logged at another commit, path or
    time (metadata that changes the log's bytes, so its `episode_id`) keeps it, so training orders
    and splits by it."""
    h = hashlib.sha256()
    for name in transitions.schema.names:
        if name not in CONTENT_UNHASHED:
            _hash(h, name)
            for value in transitions.column(name).to_pylist():
                _hash(h, value)
    return h.hexdigest()


def _hash(h, value) -> None:
    """Feed a value as typed, length-prefixed bytes: no two different values (or sequences) share them."""
    if value is None:
        h.update(b"N")
    elif isinstance(value, bool):
        h.update(b"T" if value else b"F")
    elif isinstance(value, int):
        h.update(b"i" + struct.pack("<q", value))
    elif isinstance(value, float):
        h.update(b"f" + struct.pack("<d", value))
    elif isinstance(value, (str, bytes)):
        data = value.encode() if isinstance(value, str) else value
        h.update((b"s" if isinstance(value, str) else b"b") + struct.pack("<q", len(data)))
        h.update(data)
    elif isinstance(value, list):
        h.update(b"l" + struct.pack("<q", len(value)))
        for v in value:
            _hash(h, v)
    else:
        raise TypeError(f"content_sha256: a {type(value).__name__} value; expected a Parquet column's Python value")


class DatasetError(ValueError):
    """A dataset or source that is not what it must be; the message names the file and the problem."""


def read_table(path, **kwargs) -> pa.Table:
    """`pq.read_table`, with a file that is missing or does not read as Parquet a DatasetError naming it."""
    return _parquet(pq.read_table, path, **kwargs)


def read_metadata(path) -> pq.FileMetaData:
    """A Parquet file's footer alone (its row count and schema: cheap), with the errors of read_table."""
    return _parquet(pq.read_metadata, path)


def _parquet(read, path, **kwargs):
    try:
        return read(path, **kwargs)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except (OSError, ValueError, pa.ArrowException) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        reason = reason.split(f"'{path}': ", 1)[
            -1
        ]  # Arrow's "Could not open Parquet input source '<path>': " names it twice
        raise DatasetError(
            f"{path}: unreadable as Parquet ({reason}); check the dataset with `python -m datasets validate`"
        ) from None
