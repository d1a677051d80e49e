"""`python -m datasets info|validate DIR`: what a dataset holds, and whether it is sound."""

from __future__ import annotations

import collections
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from collect.recording.files import file_sha256
from datasets import schema as S
from datasets.build import (
    content_problems,
    count_labels,
    load_manifest,
    manifest_splits,
)


def _require(out: Path) -> dict:
    if not (out / S.MANIFEST_FILE).exists():
        raise S.DatasetError(f"{out}: not a dataset (no {S.MANIFEST_FILE})")
    return load_manifest(out)


def info(out: Path) -> dict:
    out = Path(out)
    manifest = _require(out)
    episodes = S.read_table(out / S.EPISODES_FILE, columns=["episode_id", "policy", "transitions"]).to_pylist()
    for e in episodes:  # each episode's table reads as Parquet (its footer: cheap); `validate` checks the rest
        S.read_metadata(out / S.TRANSITIONS_DIR / f"{e['episode_id']}.parquet")
    per_policy = collections.Counter()
    for e in episodes:
        per_policy[e["policy"]] += e["transitions"] or 0
    labels = collections.Counter()
    picks_at: collections.Counter = collections.Counter()  # (episode_id, obs_index) -> pick labels
    pick_sources: collections.Counter = collections.Counter()
    for f in sorted((out / S.LABELS_DIR).glob("*.parquet")):
        t = S.read_table(f, columns=["episode_id", "obs_index", "kind", "source", "round"]).to_pylist()
        labels.update(f"{r['kind']}/{r['source']}/round {r['round']}" for r in t)
        for r in t:
            if r["kind"] == "pick":
                picks_at[(r["episode_id"], r["obs_index"])] += 1
                pick_sources[r["source"]] += 1
    observations = sum(e["transitions"] + 1 for e in episodes if e["transitions"])
    return {
        "dir": str(out),
        "schema_version": manifest["schema_version"],
        "counts": manifest["counts"],
        "transitions_per_policy": dict(per_policy),
        "labels": dict(labels),
        "rounds": manifest.get("rounds", []),
        "sources": len(manifest["sources"]),
        "splits": manifest_splits(manifest),
        "pick_targets": {
            "observations": observations,
            "with_pick": len(picks_at),
            "empty": observations - len(picks_at),
            "labels_per_labelled_observation": round(sum(picks_at.values()) / len(picks_at), 2) if picks_at else None,
            "most_on_one_observation": max(picks_at.values(), default=0),
            "by_source": dict(sorted(pick_sources.items())),
        },
        "label_census": manifest.get("label_census", []),
    }


def format_census(c: dict) -> str:
    """One labelling pass's census (datasets.labels.label_with_oracle), as one line."""
    per = ", ".join(f"{n}: {k}" for n, k in c["pick_labels_per_observation"].items())
    why = "; ".join(f"{reason}: {k}" for reason, k in c["no_pick"].items()) or "none"
    return (
        f"{c['labeler']} round {c['round']}: {c['observations']} observations, {c['pick_labels']} pick labels "
        f"(observations by pick labels, {per}); no pick: {why}"
    )


def format_info(r: dict) -> str:
    c = r["counts"]
    lines = [
        f"dataset {r['dir']} (schema v{r['schema_version']}): {c['episodes']} episodes, "
        f"{c['transitions']} transitions, {c['labels']} labels, {r['sources']} source logs"
    ]
    lines.append(f"  start-state splits of its logs: {', '.join(r['splits']) or 'none'}")
    for p, n in sorted(r["transitions_per_policy"].items()):
        lines.append(f"  policy {p}: {n} transitions")
    for k, n in sorted(r["labels"].items()):
        lines.append(f"  labels {k}: {n}")
    t = r["pick_targets"]
    if t["with_pick"]:
        sources = ", ".join(f"{s} {n}" for s, n in t["by_source"].items())
        lines.append(
            f"  pick targets: {t['with_pick']} of {t['observations']} observations carry a pick label "
            f"({t['empty']} empty), "
            f"{t['labels_per_labelled_observation']} labels each on average, at most {t['most_on_one_observation']}; "
            f"by source: {sources}"
        )
    for c in r["label_census"]:
        lines.append(f"  labelled {format_census(c)}")
    for rd in r["rounds"]:
        lines.append(f"  DAgger round {rd.get('round')}: {rd}")
    return "\n".join(lines)


def validate(out: Path, check_sources: bool = True) -> list[str]:
    """Every problem found, as 'file: what is wrong' lines; empty when the dataset is sound."""
    return check(out, check_sources)[0]


class _Tally:
    """A file's values out of range, counted across the batches it is read in: per check (in the
    order first made) how many, and the first row. One line per failing check, the same lines as
    for the file read whole."""

    def __init__(self, f: Path):
        self.f = f
        self.checks: dict[tuple, list] = {}  # key -> [count, first row, its detail, line(count, row, detail)]

    def rows(self, key: tuple, found, offset: int, line) -> None:
        """`found`: (row in the batch, detail) of each bad row; `line(count, row, detail)` says it."""
        c = self.checks.setdefault(key, [0, None, None, line])
        for i, detail in found:
            if not c[0]:
                c[1], c[2] = offset + i, detail
            c[0] += 1

    def values(self, what: str, values, ok, expected: str, offset: int = 0) -> None:
        """Values (None: not checked) that fail `ok`."""
        self.rows(
            (what, expected),
            ((i, v) for i, v in enumerate(values) if v is not None and not ok(v)),
            offset,
            lambda n, i, v: f"{what}: {n} value(s) {expected}, first row {i}: {v!r}",
        )

    def lines(self) -> list[str]:
        return [f"{self.f}: {line(n, i, d)}" for n, i, d, line in self.checks.values() if n]


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _in(lo, hi):
    return lambda v: _finite(v) and lo <= v <= hi


FLOAT_COLUMNS = (
    "pick_u",
    "pick_v",
    "place_u",
    "place_v",
    "pick_x",
    "pick_y",
    "pick_z",
    "place_x",
    "place_y",
    "place_z",
    "sim_seconds",
)
# The columns of a transitions file read a batch of rows at a time (most of its bytes); the
# others are read whole.
HEAVY_COLUMNS = ("obs_rgb", "next_rgb", "obs_depth", "next_depth", "obs_vertices", "next_vertices")
BATCH_ROWS = 32  # ~1 MB a row in the sim (two raw depth images): a few tens of MB in Python at most


def _scalar_ranges(tally: _Tally, t, w: int, h: int) -> None:
    lo, hi = S.COVERAGE_RANGE
    col = lambda name: t.column(name).to_pylist()  # noqa: E731
    for name in ("coverage_before", "coverage_after"):
        tally.values(name, col(name), _in(lo, hi), f"outside [{lo}, {hi}]")
    for name in ("coverage_before_px", "coverage_after_px", "true_coverage_before_px", "true_coverage_after_px"):
        tally.values(name, col(name), _in(0, w * h), f"outside [0, {w * h}] (the image's pixels)")
    tally.values("grasped", col("grasped"), lambda v: v >= 0, "negative")
    for name in FLOAT_COLUMNS:
        tally.values(name, col(name), _finite, "not finite")
    tally.values("sim_seconds", col("sim_seconds"), lambda v: not _finite(v) or v >= 0, "negative")
    for name in ("height", "width"):
        tally.values(
            name, col(name), lambda v, want={"height": h, "width": w}[name]: v == want, f"not the image's {w}x{h}"
        )


def _heavy_ranges(tally: _Tally, t, h: int, w: int, offset: int = 0) -> None:
    """Depths in the sensor's range and finite vertices, of a batch of rows starting at `offset`."""
    dlo, dhi = S.DEPTH_RANGE_MM
    for name in ("obs_depth", "next_depth"):
        found = []
        for i, raw in enumerate(t.column(name).to_pylist()):
            if raw is None or len(raw) != 2 * h * w:
                continue  # reported with the image checks
            d = np.frombuffer(raw, "<u2")
            bad = (d != 0) & ((d < dlo) | (d > dhi))
            if bad.any():
                found.append((i, (int(d[bad][0]), int(bad.sum()))))
        tally.rows(
            (name, "depth"),
            found,
            offset,
            lambda n, i, d, name=name: (
                f"{name}: {n} row(s) with depths outside the sensor's {dlo}..{dhi} mm (or 0, "
                f"no reading), first row {i}: {d[1]} pixel(s), e.g. {d[0]} mm"
            ),
        )
    for name in ("obs_vertices", "next_vertices"):

        def ok(raw):
            return len(raw) % 24 == 0 and bool(np.isfinite(np.frombuffer(raw, "<f8")).all())

        tally.values(name, t.column(name).to_pylist(), ok, "not finite float64 (n, 3) vertices", offset)


def _keypoint_ranges(tally: _Tally, t) -> None:
    for name in ("obs_keypoints_px", "next_keypoints_px"):
        tally.values(
            name,
            t.column(name).to_pylist(),
            lambda v: len(v) == 10 and all(_finite(x) for x in v),
            "not 5 finite (u, v) pairs",
        )
    for name in ("obs_keypoints_visible", "next_keypoints_visible"):
        tally.values(name, t.column(name).to_pylist(), lambda v: len(v) == 5 and None not in v, "not 5 flags")


def _episode_ranges(tally: _Tally, rows: list[dict], offset: int) -> None:
    lo, hi = S.COVERAGE_RANGE
    for name in ("coverage_start", "coverage_final", "coverage_max"):
        tally.values(name, [r[name] for r in rows], _in(lo, hi), f"outside [{lo}, {hi}]", offset)
    tally.values("transitions", [r["transitions"] for r in rows], lambda v: v >= 0, "negative", offset)
    for name, n in (("camera_K", 9), ("world_from_camera", 16)):
        tally.values(
            name,
            [r[name] for r in rows],
            lambda v, n=n: len(v) == n and all(_finite(x) for x in v),
            f"not {n} finite numbers",
            offset,
        )
    for name in ("width", "height"):
        tally.values(name, [r[name] for r in rows], lambda v: 0 < v <= 1 << 16, "not a positive image size", offset)
    for name in ("cell", "perception"):
        tally.values(name, [r[name] for r in rows], _json_or_empty, "not JSON", offset)


def _json_or_empty(v: str) -> bool:
    if not v:
        return True
    try:
        json.loads(v)
    except ValueError:
        return False
    return True


def check(out: Path, check_sources: bool = True) -> tuple[list[str], list[str]]:
    """(problems, notes): every problem as a 'file: what is wrong' line, and what could not be
    checked (a dataset written before foldcell recorded its files' hashes)."""
    out = Path(out)
    problems: list[str] = []
    try:
        manifest = _require(out)
    except S.DatasetError as err:
        return [str(err)], []
    problems, notes, corrupted = content_problems(out, manifest)
    if out / S.EPISODES_FILE in corrupted:
        return problems, notes  # the index of the episodes is not to be trusted: nothing to check the rest against
    path = out / S.EPISODES_FILE
    try:
        with pq.ParquetFile(path) as pf:
            if pf.schema_arrow != S.EPISODES:
                return problems + [f"{path}: schema differs from dataset schema v{S.SCHEMA_VERSION}"], notes
            tally, rows = _Tally(path), []
            for batch in pf.iter_batches(batch_size=128):  # the cell configs make rows of a few kB
                found = batch.to_pylist()
                _episode_ranges(tally, found, len(rows))
                rows += [{k: r[k] for k in EPISODE_KEYS} for r in found]  # what the other tables are checked by
    except Exception as err:  # noqa: BLE001 - any read failure, or values that do not decode, is a finding
        return problems + [f"{path}: unreadable ({_first_line(err)})"], notes
    problems += tally.lines()
    return problems + _check_tables(out, manifest, rows, check_sources, corrupted), notes


EPISODE_KEYS = ("episode_id", "transitions", "width", "height")


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _check_tables(
    out: Path, manifest: dict, episodes: list[dict], check_sources: bool, corrupted: set[Path]
) -> list[str]:
    """The tables against each other and their own contents; a file reported as corrupted (its
    content hash) is not read again (its one line says what is wrong with it)."""
    problems: list[str] = []
    ep_rows = {e["episode_id"]: e for e in episodes}
    if len(ep_rows) != len(episodes):
        problems.append(f"{out / S.EPISODES_FILE}: duplicate episode_id")
    for src in manifest["sources"]:
        f = Path(str(src.get("path")))
        if check_sources and f.is_file() and file_sha256(f) != src.get("sha256"):
            problems.append(f"{f}: content hash differs from the manifest (the log changed after the build)")
    observations: dict[str, int] = {}
    total = 0
    files = sorted((out / S.TRANSITIONS_DIR).glob("*.parquet"))
    if {f.stem for f in files} != set(ep_rows):
        problems.append(
            f"{out / S.TRANSITIONS_DIR}: files {sorted({f.stem for f in files} ^ set(ep_rows))} do not match "
            f"{S.EPISODES_FILE}"
        )
    for f in files:
        if f in corrupted:
            n = (ep_rows.get(f.stem) or {}).get("transitions") or 0
            observations[f.stem], total = n + 1, total + n
            continue
        try:
            found, n = _check_transitions(f, ep_rows.get(f.stem))
        except Exception as err:  # noqa: BLE001 - a file that does not read (or decode) is a finding
            problems.append(f"{f}: unreadable ({_first_line(err)})")
            continue
        problems += found
        if n is not None:
            observations[f.stem] = n + 1  # o_0 .. o_T
            total += n
    if total != manifest["counts"]["transitions"]:
        problems.append(
            f"{out / S.MANIFEST_FILE}: counts {manifest['counts']['transitions']} transitions, the tables hold {total}"
        )
    for f in sorted((out / S.LABELS_DIR).glob("*.parquet")):
        if f not in corrupted:
            problems += validate_labels(f, observations, ep_rows)
    try:
        labels = None if any(f.parent.name == S.LABELS_DIR for f in corrupted) else count_labels(out)
    except S.DatasetError:
        labels = None  # an unreadable label file, reported above
    if labels is not None and labels != manifest["counts"]["labels"]:
        problems.append(
            f"{out / S.MANIFEST_FILE}: counts {manifest['counts']['labels']} labels, the tables hold {labels}"
        )
    return problems


def _check_transitions(f: Path, e: dict | None) -> tuple[list[str], int | None]:
    """The problems of one transitions file (and its row count, None where its schema is wrong).
    Its images, depths and vertices are read BATCH_ROWS rows at a time, the rest whole."""
    problems: list[str] = []
    with pq.ParquetFile(f) as pf:
        if pf.schema_arrow != S.TRANSITIONS:
            return [f"{f}: schema differs from dataset schema v{S.SCHEMA_VERSION}"], None
        t = pf.read(columns=[c for c in S.TRANSITIONS.names if c not in HEAVY_COLUMNS], use_threads=False)
        keys = list(zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist()))
        if len(set(keys)) != len(keys):
            problems.append(f"{f}: duplicate (episode_id, step) keys")
        if any(k[0] != f.stem for k in keys):
            problems.append(f"{f}: rows of another episode")
        if e is not None and e["transitions"] != t.num_rows:
            problems.append(f"{f}: {t.num_rows} rows, {S.EPISODES_FILE} says {e['transitions']}")
        h, w = (t.column("height").to_pylist() or [0])[0], (t.column("width").to_pylist() or [0])[0]
        if e is not None and t.num_rows and (e["width"], e["height"]) != (w, h):
            problems.append(f"{f}: images {w}x{h}, {S.EPISODES_FILE} says {e['width']}x{e['height']}")
        tally = _Tally(f)
        _scalar_ranges(tally, t, w, h)
        image_problems: list[str] = []
        decoded: tuple[bytes | None, bool] = (None, False)  # the last PNG and whether it decoded
        offset = 0
        for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=list(HEAVY_COLUMNS), use_threads=False):
            _heavy_ranges(tally, batch, h, w, offset)
            for i, row in enumerate(batch.select(["obs_rgb", "next_rgb", "obs_depth", "next_depth"]).to_pylist()):
                for col in ("obs_rgb", "next_rgb"):
                    if row[col] != decoded[0]:  # o_t+1 of one row is o_t of the next: the same bytes, decoded once
                        img = cv2.imdecode(np.frombuffer(row[col], np.uint8), cv2.IMREAD_COLOR)
                        decoded = (row[col], img is not None and img.shape[:2] == (h, w))
                    if not decoded[1]:
                        image_problems.append(f"{f}: row {offset + i} {col} does not decode to a {w}x{h} image")
                for col in ("obs_depth", "next_depth"):
                    if len(row[col]) != 2 * h * w:
                        image_problems.append(
                            f"{f}: row {offset + i} {col} has {len(row[col])} bytes, expected {2 * h * w}"
                        )
            offset += batch.num_rows
    _keypoint_ranges(tally, t)
    problems += tally.lines() + image_problems
    for a, b in (("pick_u", "pick_v"), ("place_u", "place_v")):
        for i, (u, v) in enumerate(zip(t.column(a).to_pylist(), t.column(b).to_pylist())):
            if (u is not None or v is not None) and not S.point_in_image(u, v, w, h):
                problems.append(f"{f}: row {i} {a},{b}=({u}, {v}) outside the {w}x{h} image ({S.image_range(w, h)})")
    return problems, t.num_rows


def validate_labels(f: Path, observations: dict[str, int], episodes: dict[str, dict]) -> list[str]:
    try:
        return _validate_labels(f, observations, episodes)
    except Exception as err:  # noqa: BLE001 - a file that does not read (or decode) is a finding
        return [f"{f}: unreadable ({_first_line(err)})"]


LABEL_KEY = ("episode_id", "obs_index", "kind", "keypoint_name", "source", "labeler", "round", "u", "v")


def _validate_labels(f: Path, observations: dict[str, int], episodes: dict[str, dict]) -> list[str]:
    """One label file's problems, read a batch at a time; its duplicates found by Arrow's grouping
    (a label file of a large dataset holds a row per labelled point: no Python row per label)."""
    with pq.ParquetFile(f) as pf:
        if pf.schema_arrow != S.LABELS:
            return [f"{f}: schema differs from the label schema v{S.SCHEMA_VERSION}"]
        held = np.zeros(pf.metadata.num_rows, bool)  # the row's observation is in the dataset
        offset = 0
        for batch in pf.iter_batches(batch_size=1 << 16, columns=["episode_id", "obs_index"]):
            for j, (eid, k) in enumerate(zip(batch.column(0).to_pylist(), batch.column(1).to_pylist())):
                held[offset + j] = eid in episodes and 0 <= k < observations.get(eid, 0)
            offset += batch.num_rows
        duplicates = _duplicate_rows(pf.read(columns=list(LABEL_KEY)), held)
        problems = []
        offset = 0
        for batch in pf.iter_batches(batch_size=1 << 14):
            for j, r in enumerate(batch.to_pylist()):
                i = offset + j
                if not held[i]:
                    problems.append(
                        f"{f}: row {i} points at observation {r['obs_index']} of episode {r['episode_id']}, "
                        "which the dataset does not hold"
                    )
                    continue
                e = episodes[r["episode_id"]]
                w, h = e["width"], e["height"]
                # The label's point always; the second point (u2, v2) where either coordinate is given.
                for n, (u, v) in enumerate(((r["u"], r["v"]), (r["u2"], r["v2"]))):
                    if (n == 0 or u is not None or v is not None) and not S.point_in_image(u, v, w, h):
                        problems.append(
                            f"{f}: row {i} label point ({u}, {v}) lies outside the {w}x{h} image "
                            f"({S.image_range(w, h)})"
                        )
                if r["kind"] not in S.LABEL_KINDS or r["source"] not in S.LABEL_SOURCES:
                    problems.append(
                        f"{f}: row {i} kind {r['kind']!r} / source {r['source']!r}: "
                        f"expected {S.LABEL_KINDS} / {S.LABEL_SOURCES}"
                    )
                if i in duplicates:
                    problems.append(f"{f}: row {i} duplicates an earlier label")
            offset += batch.num_rows
    return problems


def _duplicate_rows(t: pa.Table, held: np.ndarray) -> set[int]:
    """The rows of `t` (among those `held`) whose LABEL_KEY an earlier held row has. Equal as
    Python compares them: -0.0 is 0.0, and a NaN equals nothing (so it is never a duplicate)."""
    keep = held.copy()
    for name in ("u", "v"):
        keep &= ~pc.fill_null(pc.is_nan(t.column(name)), False).to_numpy(zero_copy_only=False)
        t = t.set_column(t.schema.get_field_index(name), name, pc.add(t.column(name), 0.0))  # -0.0 -> 0.0
    rows = np.flatnonzero(keep)
    t = t.filter(pa.array(keep)).append_column("_row", pa.array(rows, pa.int64()))
    if t.num_rows < 2:
        return set()
    first = t.group_by(list(LABEL_KEY), use_threads=False).aggregate([("_row", "min")]).column("_row_min")
    return set(rows[~np.isin(rows, first.to_numpy())].tolist())
