"""Episode logs: one MCAP file per episode, crash-safe, readable by standard MCAP tools and viewers.

Layout (the contract, in full: docs/log-format.md). Observation k (k = 0 after the crumple,
k = t + 1 after action t) is a set of messages with MCAP `sequence` = k: `/camera/rgb`
(foxglove.CompressedImage, PNG), `/camera/depth` (foxglove.RawImage, 16UC1 millimetres), `/tf`
(foxglove.FrameTransforms: the tool pose and the camera pose), `/tool/gripper`, and in simulation
`/sim/vertices`, `/sim/keypoints`, `/sim/coverage`.
`/camera/calibration` (foxglove.CameraCalibration) is written once. Action t is `/action` and its
outcome `/step` (both `sequence` = t); the `/step` record is written last, so a step counts as
complete only once it and observation t + 1 are on disk. Timestamps are sim time, so the same
seed and config give the same bytes.

Log schema version 2 (this writer): the Foxglove channels are protobuf, with the schemas of the
official `foxglove-schemas-protobuf` package registered through `mcap-protobuf-support`, so
Foxglove, Rerun and any protobuf-aware MCAP tool decode images, calibration and transforms;
foldcell's own channels are JSON with a JSON Schema. Version 1 (foldcell's earlier logs) wrote
every channel as JSON; `read_episode` and `episode_summary` read both.

The file is written as `<name>.mcap.part`, flushed (one chunk) after every step, and renamed to
`<name>.mcap` only when complete. `read_episode` reads complete files through the index and
salvages the complete steps of a `.part` with a linear stream read.
"""

from __future__ import annotations

import base64
import json
import os
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import DecodeError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from collect.cell.camera import CameraInfo

LOG_SCHEMA_VERSION = 2
READABLE_VERSIONS = ("1", "2")  # every log schema version foldcell has written; read_episode reads them all
PART_SUFFIX = ".part"
EPISODE_METADATA = "foldcell.episode"
COMPLETE_METADATA = "foldcell.complete"
CAMERA_FRAME = "overhead"  # the camera's optical frame: x right, y down, z forward
WORLD_FRAME = "world"
TOOL_FRAME = "tool"


class LogError(ValueError):
    """An episode log that cannot be read as what it claims to be."""


_BYTES = {"type": "string", "contentEncoding": "base64"}


def _obj(title: str, props: dict) -> dict:
    return {"title": title, "type": "object", "properties": props}


# foldcell's own channels: JSON with these JSON Schemas (bytes as base64).
SCHEMAS: dict[str, dict] = {
    "foldcell.Gripper": _obj("foldcell.Gripper", {"closed": {"type": "boolean"}}),
    "foldcell.Action": _obj(
        "foldcell.Action",
        {
            "step": {"type": "integer"},
            "primitive": {"type": "string"},
            "pick_px": {"type": ["array", "null"]},
            "place_px": {"type": ["array", "null"]},
            "pick_world": {"type": ["array", "null"]},
            "place_world": {"type": ["array", "null"]},
            "policy": {"type": "string"},
            "policy_info": {"type": "object"},
        },
    ),
    "foldcell.Step": _obj(
        "foldcell.Step",
        {
            "step": {"type": "integer"},
            "coverage_before_px": {"type": "integer"},
            "coverage_after_px": {"type": "integer"},
            "coverage_before": {"type": "number"},
            "coverage_after": {"type": "number"},
            "true_coverage_before_px": {"type": ["integer", "null"]},  # sim only: from the privileged state
            "true_coverage_after_px": {"type": ["integer", "null"]},
            "sim_seconds": {"type": "number"},
            "grasped": {"type": "integer"},
            "flags": {"type": "array", "items": {"type": "string"}},
        },
    ),
    "foldcell.SimVertices": _obj(
        "foldcell.SimVertices", {"count": {"type": "integer"}, "dtype": {"type": "string"}, "data": _BYTES}
    ),
    "foldcell.SimKeypoints": _obj(
        "foldcell.SimKeypoints",
        {
            "names": {"type": "array"},
            "vertex_ids": {"type": "array"},
            "pixels": {"type": "array"},
            "visible": {"type": "array"},
        },
    ),
    "foldcell.SimCoverage": _obj("foldcell.SimCoverage", {"true_coverage_px": {"type": "integer"}}),
}

# Foxglove's well-known schemas: protobuf, from foxglove-schemas-protobuf.
PROTOBUF: dict[str, type] = {
    cls.DESCRIPTOR.full_name: cls for cls in (CameraCalibration, CompressedImage, RawImage, FrameTransforms)
}

TOPICS: dict[str, str] = {
    "/camera/calibration": "foxglove.CameraCalibration",
    "/camera/rgb": "foxglove.CompressedImage",
    "/camera/depth": "foxglove.RawImage",
    "/tf": "foxglove.FrameTransforms",
    "/tool/gripper": "foldcell.Gripper",
    "/action": "foldcell.Action",
    "/step": "foldcell.Step",
    "/sim/vertices": "foldcell.SimVertices",
    "/sim/keypoints": "foldcell.SimKeypoints",
    "/sim/coverage": "foldcell.SimCoverage",
}
OBSERVATION_TOPICS = ("/camera/rgb", "/camera/depth", "/tf", "/tool/gripper")


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_commit() -> str:
    return (_git("rev-parse", "HEAD") or "").strip() or "unknown"


def git_dirty() -> str:
    """Whether tracked files differ from the logged commit (then it is not the code that ran):
    "true", "false", or "unknown" outside a git checkout."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return "unknown" if status is None else str(bool(status.strip())).lower()


def _json(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), sort_keys=True).encode()


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z), by Shepperd's method (exact for the axis-aligned
    overhead camera; q and -q are the same rotation)."""
    r = np.asarray(r, dtype=np.float64)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > max(r[0, 0], r[1, 1], r[2, 2]):
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.array(q)
    return q / np.linalg.norm(q)


def matrix_from_pose(translation, q_wxyz) -> np.ndarray:
    """Translation (3,) and unit quaternion (w, x, y, z) -> 4x4 homogeneous transform."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    t = np.eye(4)
    t[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    t[:3, 3] = translation
    return t


def _stamp(t_ns: int) -> dict:
    return {"seconds": t_ns // 1_000_000_000, "nanos": t_ns % 1_000_000_000}


def _transform(t_ns: int, parent: str, child: str, translation, q_wxyz) -> FrameTransform:
    return FrameTransform(
        timestamp=_stamp(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(translation[0]), y=float(translation[1]), z=float(translation[2])),
        rotation=Quaternion(x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])),
    )


class EpisodeWriter:
    """Writes one episode to `<path>.part`; `close()` finishes the file and renames it to `path`."""

    def __init__(self, path: Path, metadata: dict[str, Any]):
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + PART_SUFFIX)
        self._file = open(self.part, "wb")
        # zstd (level 3) on every chunk: the raw depth images shrink to ~2 % (lz4: ~3.4 %), for
        # under a millisecond per observation; the PNGs pass through.
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="foldcell")
        self._channels = {}
        for topic, schema in TOPICS.items():
            if schema in PROTOBUF:
                sid = register_schema(self._writer, PROTOBUF[schema])  # the package's FileDescriptorSet
                self._channels[topic] = self._writer.register_channel(topic, "protobuf", sid)
            else:
                sid = self._writer.register_schema(schema, "jsonschema", _json(SCHEMAS[schema]))
                self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        meta = {"log_schema_version": str(LOG_SCHEMA_VERSION)}
        meta.update({k: v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in metadata.items()})
        self._writer.add_metadata(EPISODE_METADATA, meta)
        self.steps = 0
        self.write_seconds = 0.0  # wall time spent encoding and writing (for the log-cost figure)
        self._camera_pose = None  # (translation, quaternion wxyz) of the camera in the world

    def _add(self, topic: str, t_ns: int, data: bytes, sequence: int) -> None:
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=sequence)

    def _add_json(self, topic: str, t_ns: int, payload: dict, sequence: int) -> None:
        self._add(topic, t_ns, _json(payload), sequence)

    def write_observation(self, k: int, obs, sim_state=None) -> None:
        start = time.perf_counter()
        t_ns = int(round(obs.time * 1e9))
        ts = _stamp(t_ns)
        cam = obs.camera
        if self._camera_pose is None:
            k_mat = np.asarray(cam.intrinsics, dtype=np.float64)
            calibration = CameraCalibration(
                timestamp=ts,
                frame_id=CAMERA_FRAME,
                width=cam.width,
                height=cam.height,
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=k_mat.flatten().tolist(),
                R=np.eye(3).flatten().tolist(),
                P=np.hstack([k_mat, np.zeros((3, 1))]).flatten().tolist(),
            )
            self._add("/camera/calibration", t_ns, calibration.SerializeToString(), 0)
            pose = np.asarray(cam.world_from_camera, dtype=np.float64)
            self._camera_pose = (pose[:3, 3].copy(), quaternion_from_matrix(pose[:3, :3]))
        png = encode_png(obs.rgb, f"{self.part}: observation {k}")
        rgb = CompressedImage(timestamp=ts, frame_id=CAMERA_FRAME, format="png", data=png)
        self._add("/camera/rgb", t_ns, rgb.SerializeToString(), k)
        depth_mm = np.clip(np.round(obs.depth * 1000.0), 0, 65535).astype("<u2")
        depth = RawImage(
            timestamp=ts,
            frame_id=CAMERA_FRAME,
            width=cam.width,
            height=cam.height,
            encoding="16UC1",
            step=2 * cam.width,
            data=depth_mm.tobytes(),
        )
        self._add("/camera/depth", t_ns, depth.SerializeToString(), k)
        # The tool first (v1 readers took transforms[0]), then the camera, in every message: a viewer
        # that seeks sees both in the latest /tf.
        tf = FrameTransforms(
            transforms=[
                _transform(t_ns, WORLD_FRAME, TOOL_FRAME, obs.tool_position, obs.tool_quaternion),  # q is (w, x, y, z)
                _transform(t_ns, WORLD_FRAME, CAMERA_FRAME, *self._camera_pose),
            ]
        )
        self._add("/tf", t_ns, tf.SerializeToString(), k)
        self._add_json("/tool/gripper", t_ns, {"closed": bool(obs.gripper_closed)}, k)
        if sim_state is not None:
            verts = np.ascontiguousarray(sim_state.vertices, dtype="<f8")
            self._add_json(
                "/sim/vertices",
                t_ns,
                {"count": len(verts), "dtype": "<f8", "data": base64.b64encode(verts.tobytes()).decode()},
                k,
            )
            names = list(sim_state.keypoint_ids)
            self._add_json(
                "/sim/keypoints",
                t_ns,
                {
                    "names": names,
                    "vertex_ids": [int(sim_state.keypoint_ids[n]) for n in names],
                    "pixels": np.asarray(sim_state.keypoint_pixels, dtype=float).tolist(),
                    "visible": [bool(v) for v in sim_state.keypoint_visible],
                },
                k,
            )
            self._add_json("/sim/coverage", t_ns, {"true_coverage_px": int(sim_state.true_coverage_px)}, k)
        self.write_seconds += time.perf_counter() - start
        self._t_ns = t_ns

    def write_step(self, t: int, action: dict, record: dict) -> None:
        """Action t and its outcome; call after write_observation(t + 1). Flushes to disk."""
        start = time.perf_counter()
        self._add_json("/action", self._t_ns, {"step": t, **action}, t)
        self._add_json("/step", self._t_ns, {"step": t, **record}, t)
        self._writer.flush()  # one chunk per step: a crash loses at most the step in progress
        self.steps = t + 1
        self.write_seconds += time.perf_counter() - start

    def close(self, **summary) -> Path:
        start = time.perf_counter()
        self._writer.add_metadata(
            COMPLETE_METADATA, {"transitions": str(self.steps), **{k: str(v) for k, v in summary.items()}}
        )
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.part, self.path)  # atomic: a complete file appears whole or not at all
        self.write_seconds += time.perf_counter() - start
        return self.path

    def abandon(self) -> None:
        """Close the file handle, leaving the `.part` on disk (it is detected as crashed)."""
        if not self._file.closed:
            self._file.close()


# ---- reading -------------------------------------------------------------------------------


@dataclass
class LoggedObservation:
    """An observation as logged; the images are decoded on first access (`rgb`, `depth`)."""

    index: int
    time: float
    rgb_png: bytes  # the logged PNG, as encoded
    depth_u16: bytes  # the logged 16UC1 millimetres, row-major little-endian
    width: int
    height: int
    camera: CameraInfo
    tool_position: np.ndarray
    tool_quaternion: np.ndarray  # (w, x, y, z)
    gripper_closed: bool
    sim: dict | None = None  # vertices, keypoints, true_coverage_px
    _rgb: np.ndarray | None = field(default=None, repr=False)

    @property
    def rgb(self) -> np.ndarray:
        if self._rgb is None:
            self._rgb = decode_png(self.rgb_png, f"observation {self.index}")
        return self._rgb

    @property
    def depth(self) -> np.ndarray:
        return decode_depth(self.depth_u16, self.height, self.width)


# Fast zlib and no scanline filter: decoding is most of a training sample's cost, and an unfiltered
# PNG decodes 2.3-2.5x faster and encodes 3-4x faster than with libpng's adaptive filters, for
# 3-4 % more bytes (`python -m collect.bench.png`).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def encode_png(rgb: np.ndarray, what: str = "image") -> bytes:
    """(H, W, 3) uint8 RGB -> PNG bytes, as logs store observations."""
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]), PNG_PARAMS)
    if not ok:
        raise LogError(f"{what}: PNG encoding failed")
    return png.tobytes()


def decode_png(png: bytes, what: str = "image") -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 RGB."""
    # libpng hands over RGB directly: 15 % faster than decoding to BGR and flipping (measured)
    rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        raise LogError(f"{what}: RGB PNG does not decode")
    return rgb


def decode_depth(raw: bytes, height: int, width: int) -> np.ndarray:
    """16UC1 millimetre bytes -> (H, W) float32 metres."""
    if len(raw) != 2 * height * width:
        raise LogError(f"depth: {len(raw)} bytes for a {width}x{height} 16UC1 image (expected {2 * height * width})")
    return np.frombuffer(raw, "<u2").reshape(height, width).astype(np.float32) / 1000.0


@dataclass
class Step:
    index: int
    observation: LoggedObservation  # o_t
    action: dict  # a_t
    next_observation: LoggedObservation  # o_t+1
    record: dict  # coverage before/after, sim seconds, grasp, flags


@dataclass
class Episode:
    path: Path
    metadata: dict[str, str]
    complete: bool  # False: a crashed `.part`, of which only the complete steps were kept
    steps: list[Step] = field(default_factory=list)
    summary: dict[str, str] = field(default_factory=dict)

    @property
    def config(self) -> dict:
        return {k: _maybe_json(v) for k, v in self.metadata.items()}


def _maybe_json(v: str):
    try:
        return json.loads(v)
    except (ValueError, TypeError):
        return v


# A logged message as (topic, message encoding, schema name, record).
_Logged = tuple[str, str, str, Message]


def _payload(topic: str, encoding: str, schema_name: str, data: bytes):
    """One message of either log version as plain values, or None for a topic this reader does not use.

    Version 1 wrote the Foxglove channels as JSON (bytes base64, times {sec, nsec}); version 2 as
    protobuf. Both come out the same: times in ns, bytes as bytes, transforms by child frame."""
    if topic not in TOPICS:
        return None
    if encoding == "json":
        msg = json.loads(data)
        if topic == "/camera/rgb":
            return {
                "time_ns": msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"],
                "data": base64.b64decode(msg["data"]),
            }
        if topic == "/camera/depth":
            return {"width": int(msg["width"]), "height": int(msg["height"]), "data": base64.b64decode(msg["data"])}
        if topic == "/tf":
            return {
                tr["child_frame_id"]: ([tr["translation"][a] for a in "xyz"], [tr["rotation"][a] for a in "wxyz"])
                for tr in msg["transforms"]
            }
        if topic == "/camera/calibration":
            return {
                "width": msg["width"],
                "height": msg["height"],
                "K": msg["K"],
                "world_from_camera": msg.get("world_from_camera"),
            }
        return msg
    if encoding == "protobuf":
        cls = PROTOBUF.get(schema_name)
        if cls is None or schema_name != TOPICS[topic]:
            return None
        msg = cls.FromString(data)
        if topic == "/camera/rgb":
            return {"time_ns": msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos, "data": msg.data}
        if topic == "/camera/depth":
            return {"width": msg.width, "height": msg.height, "data": msg.data}
        if topic == "/tf":
            return {
                tr.child_frame_id: (
                    [tr.translation.x, tr.translation.y, tr.translation.z],
                    [tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z],
                )
                for tr in msg.transforms
            }
        if topic == "/camera/calibration":
            return {
                "width": msg.width,
                "height": msg.height,
                "K": list(msg.K),
                "world_from_camera": None,
            }  # the pose is on /tf
    return None


def _decode_observation(k: int, parts: dict[str, dict], camera: CameraInfo) -> LoggedObservation:
    rgb_msg, depth_msg, tf, grip = (parts[t] for t in OBSERVATION_TOPICS)
    pos, q = tf[TOOL_FRAME]
    sim = None
    if "/sim/vertices" in parts:
        v = parts["/sim/vertices"]
        sim = {
            "vertices": np.frombuffer(base64.b64decode(v["data"]), v["dtype"]).reshape(v["count"], 3),
            "keypoints": parts["/sim/keypoints"],
            "true_coverage_px": parts["/sim/coverage"]["true_coverage_px"],
        }
    t_ns = rgb_msg["time_ns"]
    return LoggedObservation(
        index=k,
        time=t_ns // 1_000_000_000 + (t_ns % 1_000_000_000) * 1e-9,
        rgb_png=rgb_msg["data"],
        depth_u16=depth_msg["data"],
        width=int(depth_msg["width"]),
        height=int(depth_msg["height"]),
        camera=camera,
        tool_position=np.array(pos, dtype=np.float64),
        tool_quaternion=np.array(q, dtype=np.float64),
        gripper_closed=bool(grip["closed"]),
        sim=sim,
    )


def _messages_indexed(f) -> tuple[Iterator[_Logged], dict[str, dict[str, str]]]:
    reader = make_reader(f)
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    messages = (
        (ch.topic, ch.message_encoding, sc.name if sc else "", msg)
        for sc, ch, msg in reader.iter_messages(log_time_order=False)
    )
    return messages, metadata


def _messages_stream(f) -> tuple[list[_Logged], dict[str, dict[str, str]]]:
    """Every record that reached the disk, up to the first truncated one."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    out: list[_Logged] = []
    metadata: dict[str, dict[str, str]] = {}
    try:
        for record in StreamReader(f, emit_chunks=False).records:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, record.message_encoding, schemas.get(record.schema_id, ""))
            elif isinstance(record, Message):
                out.append((*channels.get(record.channel_id, ("?", "", "")), record))
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
    except Exception:
        pass  # the writer died mid-record: everything before it was read
    return out, metadata


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first and the last 8 bytes of every MCAP file


def _unreadable(path: Path, err: BaseException) -> LogError:
    """A log that does not read, in one line that says why (empty, not MCAP at all, cut short,
    or damaged inside) and what was expected."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(max(0, size - len(MCAP_MAGIC)))
            tail = f.read(len(MCAP_MAGIC))
    except OSError as os_err:
        return LogError(f"{path}: unreadable ({os_err.strerror or os_err})")
    if size == 0:
        why = "an empty file (0 bytes)"
    elif head.startswith(b"PAR1"):
        why = "a Parquet file (a dataset's table)"
    elif head != MCAP_MAGIC:
        why = "not an MCAP file (it does not begin with the MCAP magic bytes)"
    elif tail != MCAP_MAGIC and not path.name.endswith(PART_SUFFIX):
        why = f"truncated ({size:,} bytes and no MCAP footer: a copy or a write cut short)"
    else:
        reason = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
        why = f"damaged ({type(err).__name__}: {reason})"
    return LogError(
        f"{path}: not a readable MCAP episode log: {why}; expected an episode log written by python -m collect"
    )


def _check_version(path: Path, meta: dict[str, str] | None) -> dict[str, str]:
    if meta is None:
        raise LogError(f"{path}: no '{EPISODE_METADATA}' metadata; not a foldcell episode log")
    version = meta.get("log_schema_version")
    if version not in READABLE_VERSIONS:
        raise LogError(
            f"{path}: log schema version {version!r}; this foldcell reads versions {' and '.join(READABLE_VERSIONS)}"
        )
    return meta


def read_episode(path, salvage: bool = True) -> Episode:
    """Read an episode log (any version in READABLE_VERSIONS) into typed steps.

    A complete `.mcap` is read through its index. A crashed `.mcap.part` is salvaged to its
    complete steps when `salvage` (the default), else refused.
    """
    path = Path(path)
    complete = not path.name.endswith(PART_SUFFIX)
    if not path.is_file():
        raise LogError(f"{path}: no such episode log")
    if not complete and not salvage:
        raise LogError(f"{path}: a crashed (partial) episode; read it with salvage=True to keep its complete steps")
    with open(path, "rb") as f:
        try:
            if complete:
                messages, metadata = _messages_indexed(f)
                messages = list(messages)
            else:
                messages, metadata = _messages_stream(f)
        except Exception as err:
            raise _unreadable(path, err) from err
    meta = _check_version(path, metadata.get(EPISODE_METADATA))
    if complete and COMPLETE_METADATA not in metadata:
        raise LogError(f"{path}: named complete but has no '{COMPLETE_METADATA}' record")

    obs_parts: dict[int, dict[str, dict]] = {}
    actions: dict[int, dict] = {}
    records: dict[int, dict] = {}
    calibration = None
    for topic, encoding, schema_name, msg in messages:
        try:
            payload = _payload(topic, encoding, schema_name, msg.data)
        except (ValueError, KeyError, TypeError, DecodeError) as err:
            raise LogError(
                f"{path}: the {topic} message of sequence {msg.sequence} does not decode ({type(err).__name__}: {err})"
            ) from err
        if payload is None:
            continue
        if topic == "/camera/calibration":
            calibration = payload
        elif topic == "/action":
            actions[msg.sequence] = payload
        elif topic == "/step":
            records[msg.sequence] = payload
        else:
            obs_parts.setdefault(msg.sequence, {})[topic] = payload
    if calibration is None:
        raise LogError(f"{path}: no camera calibration message")
    world_from_camera = calibration["world_from_camera"]
    if world_from_camera is None:  # version 2: the camera pose is the world -> overhead transform on /tf
        pose = obs_parts.get(0, {}).get("/tf", {}).get(CAMERA_FRAME)
        if pose is None:
            raise LogError(
                f"{path}: no {WORLD_FRAME} -> {CAMERA_FRAME} transform on /tf in observation 0 (the camera pose)"
            )
        world_from_camera = matrix_from_pose(*pose)
    camera = CameraInfo(
        width=calibration["width"],
        height=calibration["height"],
        intrinsics=np.array(calibration["K"], dtype=np.float64).reshape(3, 3),
        world_from_camera=np.array(world_from_camera, dtype=np.float64).reshape(4, 4),
    )
    needed = set(OBSERVATION_TOPICS)
    decoded: dict[int, LoggedObservation] = {}

    def observation(k: int) -> LoggedObservation | None:
        if k not in decoded:
            parts = obs_parts.get(k, {})
            if not needed <= set(parts) or TOOL_FRAME not in parts["/tf"]:
                return None
            decoded[k] = _decode_observation(k, parts, camera)
        return decoded[k]

    steps = []
    t = 0
    while t in records and t in actions:  # only steps whose record (written last) reached the disk
        before, after = observation(t), observation(t + 1)
        if before is None or after is None:
            break
        steps.append(Step(t, before, actions[t], after, records[t]))
        t += 1
    summary = metadata.get(COMPLETE_METADATA, {})
    if complete and int(summary.get("transitions", -1)) != len(steps):
        raise LogError(f"{path}: summary says {summary.get('transitions')} transitions, the file holds {len(steps)}")
    return Episode(path=path, metadata=meta, complete=complete, steps=steps, summary=summary)


def episode_summary(path) -> dict:
    """Cheap facts of a complete log from its metadata and step records (no image decoding)."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            if EPISODE_METADATA not in metadata or COMPLETE_METADATA not in metadata:
                raise LogError(f"{path}: not a complete foldcell episode log")
            _check_version(path, metadata[EPISODE_METADATA])
            records = [
                json.loads(msg.data) for _, _, msg in reader.iter_messages(topics=["/step"])
            ]  # JSON in every version
        except LogError:
            raise
        except Exception as err:  # truncated, zeroed or otherwise damaged: mcap's own exceptions
            raise _unreadable(path, err) from err
    return {"metadata": metadata[EPISODE_METADATA], "summary": metadata[COMPLETE_METADATA], "steps": records}


def read_rgb_png(path, index: int = 0) -> bytes:
    """The logged PNG of observation `index` of a complete log (any version), without reading the rest."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for schema, channel, msg in reader.iter_messages(topics=["/camera/rgb"]):
                if msg.sequence == index:
                    return _payload(channel.topic, channel.message_encoding, schema.name if schema else "", msg.data)[
                        "data"
                    ]
        except (ValueError, KeyError, TypeError, DecodeError) as err:
            raise LogError(f"{path}: /camera/rgb does not decode ({err})") from err
        except Exception as err:
            raise _unreadable(path, err) from err
    raise LogError(f"{path}: no observation {index} on /camera/rgb")
