"""`python -m datasets info|validate DIR`: what a dataset holds, and whether it is sound."""

from __future__ import annotations

import collections
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq

from datasets import schema as S
from datasets.build import count_labels, load_manifest, sha256


def _require(out: Path) -> dict:
    if not (out / S.MANIFEST_FILE).exists():
        raise S.DatasetError(f"{out}: not a dataset (no {S.MANIFEST_FILE})")
    return load_manifest(out)


def info(out: Path) -> dict:
    out = Path(out)
    manifest = _require(out)
    episodes = pq.read_table(out / S.EPISODES_FILE).to_pylist()
    per_policy = collections.Counter()
    for e in episodes:
        per_policy[e["policy"]] += e["transitions"]
    labels = collections.Counter()
    for f in sorted((out / S.LABELS_DIR).glob("*.parquet")):
        t = pq.read_table(f, columns=["kind", "source", "round"]).to_pylist()
        labels.update(f"{r['kind']}/{r['source']}/round {r['round']}" for r in t)
    return {
        "dir": str(out),
        "schema_version": manifest["schema_version"],
        "counts": manifest["counts"],
        "transitions_per_policy": dict(per_policy),
        "labels": dict(labels),
        "rounds": manifest.get("rounds", []),
        "sources": len(manifest["sources"]),
    }


def format_info(r: dict) -> str:
    c = r["counts"]
    lines = [f"dataset {r['dir']} (schema v{r['schema_version']}): {c['episodes']} episodes, {c['transitions']} transitions, {c['labels']} labels, {r['sources']} source logs"]
    for p, n in sorted(r["transitions_per_policy"].items()):
        lines.append(f"  policy {p}: {n} transitions")
    for k, n in sorted(r["labels"].items()):
        lines.append(f"  labels {k}: {n}")
    for rd in r["rounds"]:
        lines.append(f"  DAgger round {rd.get('round')}: {rd}")
    return "\n".join(lines)


def validate(out: Path, check_sources: bool = True) -> list[str]:
    """Every problem found, as 'file: what is wrong' lines; empty when the dataset is sound."""
    out = Path(out)
    problems: list[str] = []
    try:
        manifest = _require(out)
    except S.DatasetError as err:
        return [str(err)]
    try:
        episodes = pq.read_table(out / S.EPISODES_FILE)
    except Exception as err:  # noqa: BLE001 - any read failure is a finding
        return [f"{out / S.EPISODES_FILE}: unreadable ({err})"]
    if episodes.schema != S.EPISODES:
        problems.append(f"{out / S.EPISODES_FILE}: schema differs from dataset schema v{S.SCHEMA_VERSION}")
    ep_rows = {e["episode_id"]: e for e in episodes.to_pylist()}
    if len(ep_rows) != episodes.num_rows:
        problems.append(f"{out / S.EPISODES_FILE}: duplicate episode_id")
    for src in manifest["sources"]:
        f = Path(src["path"])
        if check_sources and f.exists() and sha256(f) != src["sha256"]:
            problems.append(f"{f}: content hash differs from the manifest (the log changed after the build)")
    observations: dict[str, int] = {}
    total = 0
    files = sorted((out / S.TRANSITIONS_DIR).glob("*.parquet"))
    if {f.stem for f in files} != set(ep_rows):
        problems.append(f"{out / S.TRANSITIONS_DIR}: files {sorted({f.stem for f in files} ^ set(ep_rows))} do not match {S.EPISODES_FILE}")
    for f in files:
        try:
            t = pq.read_table(f)
        except Exception as err:  # noqa: BLE001
            problems.append(f"{f}: unreadable ({err})")
            continue
        if t.schema != S.TRANSITIONS:
            problems.append(f"{f}: schema differs from dataset schema v{S.SCHEMA_VERSION}")
            continue
        keys = list(zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist()))
        if len(set(keys)) != len(keys):
            problems.append(f"{f}: duplicate (episode_id, step) keys")
        if any(k[0] != f.stem for k in keys):
            problems.append(f"{f}: rows of another episode")
        e = ep_rows.get(f.stem)
        if e is not None and e["transitions"] != t.num_rows:
            problems.append(f"{f}: {t.num_rows} rows, {S.EPISODES_FILE} says {e['transitions']}")
        h, w = (t.column("height").to_pylist() or [0])[0], (t.column("width").to_pylist() or [0])[0]
        for i, row in enumerate(t.select(["obs_rgb", "next_rgb", "obs_depth", "next_depth"]).to_pylist()):
            for col in ("obs_rgb", "next_rgb"):
                img = cv2.imdecode(np.frombuffer(row[col], np.uint8), cv2.IMREAD_COLOR)
                if img is None or img.shape[:2] != (h, w):
                    problems.append(f"{f}: row {i} {col} does not decode to a {w}x{h} image")
            for col in ("obs_depth", "next_depth"):
                if len(row[col]) != 2 * h * w:
                    problems.append(f"{f}: row {i} {col} has {len(row[col])} bytes, expected {2 * h * w}")
        observations[f.stem] = t.num_rows + 1  # o_0 .. o_T
        for a, b in (("pick_u", "pick_v"), ("place_u", "place_v")):
            for i, (u, v) in enumerate(zip(t.column(a).to_pylist(), t.column(b).to_pylist())):
                if (u is not None or v is not None) and not S.point_in_image(u, v, w, h):
                    problems.append(f"{f}: row {i} {a},{b}=({u}, {v}) outside the {w}x{h} image ({S.image_range(w, h)})")
        total += t.num_rows
    if total != manifest["counts"]["transitions"]:
        problems.append(f"{out / S.MANIFEST_FILE}: counts {manifest['counts']['transitions']} transitions, the tables hold {total}")
    for f in sorted((out / S.LABELS_DIR).glob("*.parquet")):
        problems += validate_labels(f, observations, ep_rows)
    if count_labels(out) != manifest["counts"]["labels"]:
        problems.append(f"{out / S.MANIFEST_FILE}: counts {manifest['counts']['labels']} labels, the tables hold {count_labels(out)}")
    return problems


def validate_labels(f: Path, observations: dict[str, int], episodes: dict[str, dict]) -> list[str]:
    problems = []
    try:
        t = pq.read_table(f)
    except Exception as err:  # noqa: BLE001
        return [f"{f}: unreadable ({err})"]
    if t.schema != S.LABELS:
        return [f"{f}: schema differs from the label schema v{S.SCHEMA_VERSION}"]
    seen = set()
    for i, r in enumerate(t.to_pylist()):
        e = episodes.get(r["episode_id"])
        if e is None or not 0 <= r["obs_index"] < observations.get(r["episode_id"], 0):
            problems.append(f"{f}: row {i} points at observation {r['obs_index']} of episode {r['episode_id']}, which the dataset does not hold")
            continue
        w, h = e["width"], e["height"]
        # The label's point always; the second point (u2, v2) where either coordinate is given.
        for j, (u, v) in enumerate(((r["u"], r["v"]), (r["u2"], r["v2"]))):
            if (j == 0 or u is not None or v is not None) and not S.point_in_image(u, v, w, h):
                problems.append(f"{f}: row {i} label point ({u}, {v}) lies outside the {w}x{h} image ({S.image_range(w, h)})")
        if r["kind"] not in S.LABEL_KINDS or r["source"] not in S.LABEL_SOURCES:
            problems.append(f"{f}: row {i} kind {r['kind']!r} / source {r['source']!r}: expected {S.LABEL_KINDS} / {S.LABEL_SOURCES}")
        key = (r["episode_id"], r["obs_index"], r["kind"], r["keypoint_name"], r["source"], r["labeler"], r["round"], r["u"], r["v"])
        if key in seen:
            problems.append(f"{f}: row {i} duplicates an earlier label")
        seen.add(key)
    return problems
