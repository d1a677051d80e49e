"""`python -m datasets build`: episode logs -> a dataset directory, incrementally and atomically.

Only logs not yet in the dataset are read; their rows go to new files. The new dataset is
assembled in a temporary sibling directory (existing files hard-linked, never modified) and
swapped into place by rename, so a failed or interrupted build never leaves a half-written
dataset where a good one was.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from collect.log import PART_SUFFIX, LogError, read_episode
from datasets import schema as S

PARQUET_OPTIONS = dict(
    compression={**{c: "NONE" for c in S.UNCOMPRESSED_COLUMNS}, **{c: "ZSTD" for c in S.TRANSITIONS.names if c not in S.UNCOMPRESSED_COLUMNS}},
    use_dictionary=["episode_id", "policy", "primitive"],
    write_statistics=["episode_id", "step"],
)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def find_logs(sources: list[Path]) -> tuple[list[Path], list[Path]]:
    """Complete logs and crashed (.part) logs under the given files and run directories."""
    complete, partial = [], []
    for src in sources:
        src = Path(src)
        if src.is_dir():
            files = sorted(src.rglob("*.mcap")) + sorted(src.rglob(f"*.mcap*{PART_SUFFIX}"))
            if not files:
                raise S.DatasetError(f"{src}: no episode logs (*.mcap) in this directory")
        elif src.is_file():
            files = [src]
        else:
            raise S.DatasetError(f"{src}: no such file or directory")
        for f in files:
            (partial if f.name.endswith(PART_SUFFIX) else complete).append(f)
    return complete, partial


def load_manifest(out: Path) -> dict | None:
    path = out / S.MANIFEST_FILE
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except ValueError as err:
        raise S.DatasetError(f"{path}: unreadable manifest ({err})") from err
    if manifest.get("schema_version") != S.SCHEMA_VERSION:
        raise S.DatasetError(
            f"{out}: built with dataset schema version {manifest.get('schema_version')!r}; this foldcell reads version "
            f"{S.SCHEMA_VERSION}. Rebuild it from its logs into a new directory."
        )
    return manifest


def _vertices(sim: dict | None) -> bytes | None:
    return None if sim is None else np.ascontiguousarray(sim["vertices"], "<f8").tobytes()


def _kp_px(sim):
    return None if sim is None else [float(x) for p in sim["keypoints"]["pixels"] for x in p]


def _kp_vis(sim):
    return None if sim is None else [bool(v) for v in sim["keypoints"]["visible"]]


def _xyz(v, i):
    return None if v is None else float(v[i])


def episode_tables(path: Path, digest: str) -> tuple[pa.Table, dict]:
    ep = read_episode(path, salvage=False)
    eid = digest[:16]
    rows = {name: [] for name in S.TRANSITIONS.names}
    for st in ep.steps:
        o, n, a, r = st.observation, st.next_observation, st.action, st.record
        pick, place = a.get("pick_px"), a.get("place_px")
        pw, qw = a.get("pick_world"), a.get("place_world")
        values = {
            "episode_id": eid,
            "step": st.index,
            "policy": a.get("policy", ep.metadata.get("policy_name", "")),
            "primitive": a["primitive"],
            "obs_rgb": o.rgb_png,
            "next_rgb": n.rgb_png,
            "obs_depth": o.depth_u16,
            "next_depth": n.depth_u16,
            "height": o.height,
            "width": o.width,
            "pick_u": _xyz(pick, 0),
            "pick_v": _xyz(pick, 1),
            "place_u": _xyz(place, 0),
            "place_v": _xyz(place, 1),
            "pick_x": _xyz(pw, 0),
            "pick_y": _xyz(pw, 1),
            "pick_z": _xyz(pw, 2),
            "place_x": _xyz(qw, 0),
            "place_y": _xyz(qw, 1),
            "place_z": _xyz(qw, 2),
            "coverage_before": r["coverage_before"],
            "coverage_after": r["coverage_after"],
            "coverage_before_px": r["coverage_before_px"],
            "coverage_after_px": r["coverage_after_px"],
            "true_coverage_before_px": r.get("true_coverage_before_px"),
            "true_coverage_after_px": r.get("true_coverage_after_px"),
            "grasped": r.get("grasped"),
            "sim_seconds": r.get("sim_seconds"),
            "flags": list(r.get("flags", [])),
            "obs_vertices": _vertices(o.sim),
            "next_vertices": _vertices(n.sim),
            "obs_keypoints_px": _kp_px(o.sim),
            "next_keypoints_px": _kp_px(n.sim),
            "obs_keypoints_visible": _kp_vis(o.sim),
            "next_keypoints_visible": _kp_vis(n.sim),
        }
        for k, v in values.items():
            rows[k].append(v)
    table = pa.table(rows, schema=S.TRANSITIONS)
    cam = ep.steps[0].observation.camera if ep.steps else None
    cov = [st.record["coverage_before"] for st in ep.steps[:1]] + [st.record["coverage_after"] for st in ep.steps]
    first_sim = ep.steps[0].observation.sim if ep.steps else None
    episode = {
        "episode_id": eid,
        "source": str(path),
        "source_sha256": digest,
        "episode_index": int(ep.metadata.get("episode_index", -1)),
        "seed": int(ep.metadata.get("seed", -1)),
        "policy": ep.metadata.get("policy_name") or (ep.steps[0].action.get("policy", "") if ep.steps else ""),
        "transitions": len(ep.steps),
        "ended": ep.summary.get("ended", ""),
        "coverage_start": cov[0] if cov else None,
        "coverage_final": cov[-1] if cov else None,
        "coverage_max": max(cov) if cov else None,
        "camera_K": None if cam is None else cam.intrinsics.flatten().tolist(),
        "world_from_camera": None if cam is None else cam.world_from_camera.flatten().tolist(),
        "width": None if cam is None else cam.width,
        "height": None if cam is None else cam.height,
        "keypoint_vertex_ids": None if first_sim is None else [int(i) for i in first_sim["keypoints"]["vertex_ids"]],
        "cell": ep.metadata.get("cell", ""),
        "perception": ep.metadata.get("perception", ""),
    }
    return table, episode


def build(sources: list[Path], out: Path, command: list[str], strict: bool = False) -> dict:
    """Add the logs under `sources` to the dataset at `out` (created if missing)."""
    out = Path(out)
    complete, partial = find_logs(sources)
    if partial and strict:
        raise S.DatasetError("crashed (partial) logs: " + ", ".join(map(str, partial)) + "; complete their runs first (re-run collect)")
    for p in partial:
        tqdm.write(f"skipping crashed episode log {p}: a partial .part file (collect resumes and re-collects it)")
    manifest = load_manifest(out) or {
        "schema_version": S.SCHEMA_VERSION,
        "sources": [],
        "counts": {"episodes": 0, "transitions": 0, "labels": 0},
        "commands": [],
        "rounds": [],
    }
    known = {s["sha256"] for s in manifest["sources"]}
    with staged(out) as tmp:
        episodes = pq.read_table(out / S.EPISODES_FILE).to_pylist() if (out / S.EPISODES_FILE).exists() else []
        added, skipped_dupes = 0, 0
        digests = {path: sha256(path) for path in tqdm(complete, desc="hash", unit="log", leave=False)}
        new = []
        for path in complete:
            if digests[path] in known or digests[path] in {d for _, d in new}:
                skipped_dupes += 1
                continue
            new.append((path, digests[path]))
        for path, digest in tqdm(new, desc="build", unit="episode"):
            try:
                table, episode = episode_tables(path, digest)
            except LogError as err:
                raise S.DatasetError(str(err)) from err
            pq.write_table(table, tmp / S.TRANSITIONS_DIR / f"{episode['episode_id']}.parquet", **PARQUET_OPTIONS)
            episodes.append(episode)
            manifest["sources"].append({"path": str(path), "sha256": digest, "episode_id": episode["episode_id"], "transitions": episode["transitions"]})
            added += 1
        episodes.sort(key=lambda e: e["episode_id"])
        manifest["sources"].sort(key=lambda s: s["episode_id"])
        (tmp / S.EPISODES_FILE).unlink(missing_ok=True)  # a link to the old version: replace, never modify
        pq.write_table(pa.Table.from_pylist(episodes, schema=S.EPISODES), tmp / S.EPISODES_FILE)
        manifest["counts"]["episodes"] = len(episodes)
        manifest["counts"]["transitions"] = int(sum(e["transitions"] for e in episodes))
        manifest["commands"].append(command)
        write_manifest(tmp, manifest)
    return {"added": added, "already_present": skipped_dupes, "skipped_partial": len(partial), **manifest["counts"]}


@contextlib.contextmanager
def staged(out: Path, source: Path | None = None):
    """A temporary sibling of `out` holding hard links to the files of `source` (default `out`);
    swapped into place as `out` when the block succeeds, deleted when it fails. Files are only
    ever added or replaced in it, never modified, so the links never alter the original."""
    source = out if source is None else source
    tmp = out.with_name(f".{out.name}.building-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / S.TRANSITIONS_DIR).mkdir(parents=True)
    (tmp / S.LABELS_DIR).mkdir()
    try:
        if source.exists():
            for f in source.rglob("*"):
                if f.is_file():
                    dest = tmp / f.relative_to(source)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    os.link(f, dest)
        yield tmp
        swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_manifest(root: Path, manifest: dict) -> None:
    """Recount the labels and (re)write the manifest as a new file (the old one may be a link)."""
    manifest["counts"]["labels"] = count_labels(root)
    path = root / S.MANIFEST_FILE
    path.unlink(missing_ok=True)
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True))


def count_labels(root: Path) -> int:
    return sum(pq.ParquetFile(f).metadata.num_rows for f in sorted((root / S.LABELS_DIR).glob("*.parquet")))


def swap_into_place(tmp: Path, out: Path) -> None:
    """Replace `out` by the finished `tmp`: at every moment a complete dataset is at `out` or `out.old`."""
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out)
