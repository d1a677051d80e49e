"""Episode logs: one MCAP file per episode, crash-safe, readable by standard MCAP tools.

Layout (the contract, in full: docs/log-format.md). Observation k (k = 0 after the crumple,
k = t + 1 after action t) is a set of messages with MCAP `sequence` = k: `/camera/rgb`
(foxglove.CompressedImage, PNG), `/camera/depth` (foxglove.RawImage, 16UC1 millimetres), `/tf`
(foxglove.FrameTransforms, the tool pose), `/tool/gripper`, and in simulation `/sim/vertices`,
`/sim/keypoints`, `/sim/coverage`.
`/camera/calibration` (foxglove.CameraCalibration) is written once. Action t is `/action` and its
outcome `/step` (both `sequence` = t); the `/step` record is written last, so a step counts as
complete only once it and observation t + 1 are on disk. Timestamps are sim time, so the same
seed and config give the same bytes.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from collect.camera import CameraInfo

LOG_SCHEMA_VERSION = 1
PART_SUFFIX = ".part"
EPISODE_METADATA = "foldcell.episode"
COMPLETE_METADATA = "foldcell.complete"


class LogError(ValueError):
    """An episode log that cannot be read as what it claims to be."""


def _time(sec_ns: int) -> dict:
    return {"sec": sec_ns // 1_000_000_000, "nsec": sec_ns % 1_000_000_000}


_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_BYTES = {"type": "string", "contentEncoding": "base64"}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}


def _obj(title: str, props: dict) -> dict:
    return {"title": title, "type": "object", "properties": props}


# Foxglove's well-known schemas (JSON encoding, bytes as base64) and foldcell's own.
SCHEMAS: dict[str, dict] = {
    "foxglove.CompressedImage": _obj(
        "foxglove.CompressedImage", {"timestamp": _TIME, "frame_id": {"type": "string"}, "data": _BYTES, "format": {"type": "string"}}
    ),
    "foxglove.RawImage": _obj(
        "foxglove.RawImage",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer"},
            "height": {"type": "integer"},
            "encoding": {"type": "string"},
            "step": {"type": "integer"},
            "data": _BYTES,
        },
    ),
    "foxglove.CameraCalibration": _obj(
        "foxglove.CameraCalibration",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer"},
            "height": {"type": "integer"},
            "distortion_model": {"type": "string"},
            **{k: {"type": "array", "items": {"type": "number"}} for k in ("D", "K", "R", "P")},
        },
    ),
    "foxglove.FrameTransforms": _obj(
        "foxglove.FrameTransforms",
        {
            "transforms": {
                "type": "array",
                "items": _obj(
                    "foxglove.FrameTransform",
                    {
                        "timestamp": _TIME,
                        "parent_frame_id": {"type": "string"},
                        "child_frame_id": {"type": "string"},
                        "translation": _VEC3,
                        "rotation": _QUAT,
                    },
                ),
            }
        },
    ),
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
        {"names": {"type": "array"}, "vertex_ids": {"type": "array"}, "pixels": {"type": "array"}, "visible": {"type": "array"}},
    ),
    "foldcell.SimCoverage": _obj("foldcell.SimCoverage", {"true_coverage_px": {"type": "integer"}}),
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


class EpisodeWriter:
    """Writes one episode to `<path>.part`; `close()` finishes the file and renames it to `path`."""

    def __init__(self, path: Path, metadata: dict[str, Any]):
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + PART_SUFFIX)
        self._file = open(self.part, "wb")
        # lz4 on everything: it costs little on the PNG payloads and shrinks the rest.
        self._writer = Writer(self._file, compression=CompressionType.LZ4)
        self._writer.start(profile="", library="foldcell")
        self._channels = {}
        for topic, schema in TOPICS.items():
            sid = self._writer.register_schema(schema, "jsonschema", _json(SCHEMAS[schema]))
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        meta = {"log_schema_version": str(LOG_SCHEMA_VERSION)}
        meta.update({k: v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in metadata.items()})
        self._writer.add_metadata(EPISODE_METADATA, meta)
        self.steps = 0
        self.write_seconds = 0.0  # wall time spent encoding and writing (for the log-cost figure)
        self._calibrated = False

    def _add(self, topic: str, t_ns: int, payload: dict, sequence: int) -> None:
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=_json(payload), publish_time=t_ns, sequence=sequence)

    def write_observation(self, k: int, obs, sim_state=None) -> None:
        start = time.perf_counter()
        t_ns = int(round(obs.time * 1e9))
        ts = _time(t_ns)
        cam = obs.camera
        if not self._calibrated:
            k_mat = cam.intrinsics
            p = np.hstack([k_mat, np.zeros((3, 1))])
            self._add(
                "/camera/calibration",
                t_ns,
                {
                    "timestamp": ts,
                    "frame_id": "overhead",
                    "width": cam.width,
                    "height": cam.height,
                    "distortion_model": "plumb_bob",
                    "D": [0.0] * 5,
                    "K": k_mat.flatten().tolist(),
                    "R": np.eye(3).flatten().tolist(),
                    "P": p.flatten().tolist(),
                    "world_from_camera": cam.world_from_camera.flatten().tolist(),
                },
                0,
            )
            self._calibrated = True
        ok, png = cv2.imencode(".png", np.ascontiguousarray(obs.rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise LogError(f"{self.part}: PNG encoding of observation {k} failed")
        self._add("/camera/rgb", t_ns, {"timestamp": ts, "frame_id": "overhead", "format": "png", "data": base64.b64encode(png.tobytes()).decode()}, k)
        depth_mm = np.clip(np.round(obs.depth * 1000.0), 0, 65535).astype("<u2")
        self._add(
            "/camera/depth",
            t_ns,
            {
                "timestamp": ts,
                "frame_id": "overhead",
                "width": cam.width,
                "height": cam.height,
                "encoding": "16UC1",
                "step": 2 * cam.width,
                "data": base64.b64encode(depth_mm.tobytes()).decode(),
            },
            k,
        )
        pos, q = obs.tool_position, obs.tool_quaternion  # q is (w, x, y, z)
        self._add(
            "/tf",
            t_ns,
            {
                "transforms": [
                    {
                        "timestamp": ts,
                        "parent_frame_id": "world",
                        "child_frame_id": "tool",
                        "translation": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
                        "rotation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])},
                    }
                ]
            },
            k,
        )
        self._add("/tool/gripper", t_ns, {"closed": bool(obs.gripper_closed)}, k)
        if sim_state is not None:
            verts = np.ascontiguousarray(sim_state.vertices, dtype="<f8")
            self._add("/sim/vertices", t_ns, {"count": len(verts), "dtype": "<f8", "data": base64.b64encode(verts.tobytes()).decode()}, k)
            names = list(sim_state.keypoint_ids)
            self._add(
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
            self._add("/sim/coverage", t_ns, {"true_coverage_px": int(sim_state.true_coverage_px)}, k)
        self.write_seconds += time.perf_counter() - start
        self._t_ns = t_ns

    def write_step(self, t: int, action: dict, record: dict) -> None:
        """Action t and its outcome; call after write_observation(t + 1). Flushes to disk."""
        start = time.perf_counter()
        self._add("/action", self._t_ns, {"step": t, **action}, t)
        self._add("/step", self._t_ns, {"step": t, **record}, t)
        self._writer.flush()  # one chunk per step: a crash loses at most the step in progress
        self.steps = t + 1
        self.write_seconds += time.perf_counter() - start

    def close(self, **summary) -> Path:
        start = time.perf_counter()
        self._writer.add_metadata(COMPLETE_METADATA, {"transitions": str(self.steps), **{k: str(v) for k, v in summary.items()}})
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


def decode_png(png: bytes, what: str = "image") -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 RGB."""
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise LogError(f"{what}: RGB PNG does not decode")
    return np.ascontiguousarray(bgr[..., ::-1])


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


def _decode_observation(k: int, parts: dict[str, dict], camera: CameraInfo) -> LoggedObservation:
    rgb_msg, depth_msg, tf, grip = (parts[t] for t in OBSERVATION_TOPICS)
    tr = tf["transforms"][0]
    q = tr["rotation"]
    sim = None
    if "/sim/vertices" in parts:
        v = parts["/sim/vertices"]
        sim = {
            "vertices": np.frombuffer(base64.b64decode(v["data"]), v["dtype"]).reshape(v["count"], 3),
            "keypoints": parts["/sim/keypoints"],
            "true_coverage_px": parts["/sim/coverage"]["true_coverage_px"],
        }
    ts = rgb_msg["timestamp"]
    return LoggedObservation(
        index=k,
        time=ts["sec"] + ts["nsec"] * 1e-9,
        rgb_png=base64.b64decode(rgb_msg["data"]),
        depth_u16=base64.b64decode(depth_msg["data"]),
        width=int(depth_msg["width"]),
        height=int(depth_msg["height"]),
        camera=camera,
        tool_position=np.array([tr["translation"][a] for a in "xyz"]),
        tool_quaternion=np.array([q["w"], q["x"], q["y"], q["z"]]),
        gripper_closed=bool(grip["closed"]),
        sim=sim,
    )


def _messages_indexed(path: Path, f) -> tuple[Iterator[tuple[str, Message]], dict[str, dict[str, str]]]:
    reader = make_reader(f)
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return ((ch.topic, msg) for _, ch, msg in reader.iter_messages(log_time_order=False)), metadata


def _messages_stream(f) -> tuple[list[tuple[str, Message]], dict[str, dict[str, str]]]:
    """Every record that reached the disk, up to the first truncated one."""
    channels: dict[int, str] = {}
    out: list[tuple[str, Message]] = []
    metadata: dict[str, dict[str, str]] = {}
    try:
        for record in StreamReader(f, emit_chunks=False).records:
            if hasattr(record, "topic") and hasattr(record, "message_encoding"):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                out.append((channels.get(record.channel_id, "?"), record))
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
    except Exception:
        pass  # the writer died mid-record: everything before it was read
    return out, metadata


def read_episode(path, salvage: bool = True) -> Episode:
    """Read an episode log into typed steps.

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
                messages, metadata = _messages_indexed(path, f)
                messages = list(messages)
            else:
                messages, metadata = _messages_stream(f)
        except Exception as err:
            raise LogError(f"{path}: not a readable MCAP episode log ({err})") from err
    meta = metadata.get(EPISODE_METADATA)
    if meta is None:
        raise LogError(f"{path}: no '{EPISODE_METADATA}' metadata; not a foldcell episode log")
    version = meta.get("log_schema_version")
    if version != str(LOG_SCHEMA_VERSION):
        raise LogError(f"{path}: log schema version {version!r}; this foldcell reads version {LOG_SCHEMA_VERSION}")
    if complete and COMPLETE_METADATA not in metadata:
        raise LogError(f"{path}: named complete but has no '{COMPLETE_METADATA}' record")

    obs_parts: dict[int, dict[str, dict]] = {}
    actions: dict[int, dict] = {}
    records: dict[int, dict] = {}
    calibration = None
    for topic, msg in messages:
        payload = json.loads(msg.data)
        if topic == "/camera/calibration":
            calibration = payload
        elif topic == "/action":
            actions[msg.sequence] = payload
        elif topic == "/step":
            records[msg.sequence] = payload
        elif topic in TOPICS:
            obs_parts.setdefault(msg.sequence, {})[topic] = payload
    if calibration is None:
        raise LogError(f"{path}: no camera calibration message")
    camera = CameraInfo(
        width=calibration["width"],
        height=calibration["height"],
        intrinsics=np.array(calibration["K"], dtype=np.float64).reshape(3, 3),
        world_from_camera=np.array(calibration["world_from_camera"], dtype=np.float64).reshape(4, 4),
    )
    needed = set(OBSERVATION_TOPICS)
    decoded: dict[int, LoggedObservation] = {}

    def observation(k: int) -> LoggedObservation | None:
        if k not in decoded:
            parts = obs_parts.get(k, {})
            if not needed <= set(parts):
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
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        if EPISODE_METADATA not in metadata or COMPLETE_METADATA not in metadata:
            raise LogError(f"{path}: not a complete foldcell episode log")
        records = [json.loads(msg.data) for _, _, msg in reader.iter_messages(topics=["/step"])]
    return {"metadata": metadata[EPISODE_METADATA], "summary": metadata[COMPLETE_METADATA], "steps": records}
