"""`python -m datasets build`: episode logs -> a dataset directory, incrementally and atomically.

Only logs not yet in the dataset are read; their rows go to new files. The new dataset is
assembled in a temporary sibling directory (existing files hard-linked, never modified) and
swapped into place by rename, so a failed or interrupted build never leaves a half-written
dataset where a good one was.

Writers of one dataset (build, label, a DAgger round, an export into it) take its lock, the
sibling file `.NAME.lock`, for the whole write: a second writer is refused naming the first. The
output path must be new, an empty directory or a dataset (`manifest.json`); anything else is
refused before anything is written, and nothing that is not foldcell's own staging is ever moved
or deleted. Staging directories left by stopped processes are removed at the next write.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import glob
import hashlib
import itertools
import json
import os
import re
import shutil
import sys
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from collect.recording.files import file_sha256
from collect.recording.locks import acquire, alive
from collect.recording.log import PART_SUFFIX, LogError, read_episode
from collect.recording.splits import UNRECORDED
from datasets import schema as S

# `.NAME.building-PID` (a build, label or DAgger round), `.NAME.exporting-PID` (an export), and
# `.NAME.old-PID` (the previous version, during the swap of a new one into place).
STAGING = re.compile(r"\.(?P<name>.+)\.(?P<kind>building|exporting|old)-(?P<pid>\d+)")

PARQUET_OPTIONS = dict(
    compression={
        **{c: "NONE" for c in S.UNCOMPRESSED_COLUMNS},
        **{c: "ZSTD" for c in S.TRANSITIONS.names if c not in S.UNCOMPRESSED_COLUMNS},
    },
    use_dictionary=["episode_id", "policy", "primitive"],
    write_statistics=["episode_id", "step"],
)
IN_FLIGHT_PER_WORKER = 4  # tasks queued per build worker: enough to keep it busy, few to hold
EPISODE_BATCH = 256  # episode rows kept as Python dicts before they become one Arrow batch


def expand_sources(sources: list) -> list[Path]:
    """The sources as given to build, with `@LIST` files read and globs expanded (sorted), each
    path once, in order. A list file holds one path or glob per line, relative to the list's own
    directory; blank lines and lines starting with `#` are skipped. A path that exists is taken as
    it is, even if it holds glob characters; a glob that matches nothing, a missing or empty list
    file and a missing path in a list are refused naming them."""
    out: dict[str, None] = {}  # an ordered set
    for src in sources:
        text = str(src)
        if text.startswith("@"):
            for p in _list_file(Path(text[1:])):
                out.setdefault(str(p))
        else:
            for p in _expand(text, text):
                out.setdefault(str(p))
    return [Path(p) for p in out]


def _expand(pattern: str, where: str) -> list[Path]:
    if os.path.lexists(pattern) or not glob.has_magic(pattern):
        return [Path(pattern)]
    matches = sorted(glob.glob(pattern, recursive=True))
    if not matches:
        raise S.DatasetError(f"{where}: no file or directory matches this pattern")
    return [Path(m) for m in matches]


def _list_file(path: Path) -> list[Path]:
    if not path.is_file():
        raise S.DatasetError(
            f"@{path}: no such list file (expected a file of episode log paths or globs, one per line)"
        )
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise S.DatasetError(f"@{path}: unreadable list file ({getattr(err, 'strerror', None) or err})") from None
    found = []
    for n, line in enumerate(lines, 1):
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        where = f"{path}: line {n}: {entry}"
        if entry.startswith("@"):
            raise S.DatasetError(f"{where}: list files do not nest; give it to build as a source of its own")
        entry = entry if os.path.isabs(entry) else os.path.join(path.parent, entry)
        for p in _expand(entry, where):
            if not p.exists():
                raise S.DatasetError(f"{where}: no such file or directory")
            found.append(p)
    if not found:
        raise S.DatasetError(f"@{path}: no paths or globs in it (only blank lines and # comments)")
    return found


def find_logs(sources: list[Path]) -> tuple[list[Path], list[Path]]:
    """Complete logs and crashed (.part) logs under the given files and run directories, each file
    once (a run directory and a glob of its logs name the same files)."""
    complete, partial, seen = [], [], set()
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
            if f.resolve() not in seen:
                seen.add(f.resolve())
                (partial if f.name.endswith(PART_SUFFIX) else complete).append(f)
    return complete, partial


def load_manifest(out: Path) -> dict | None:
    path = Path(out) / S.MANIFEST_FILE
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise S.DatasetError(f"{path}: unreadable manifest ({err})") from err
    if not isinstance(manifest, dict):
        raise S.DatasetError(f"{path}: unreadable manifest (a JSON {type(manifest).__name__}, expected an object)")
    if manifest.get("schema_version") != S.SCHEMA_VERSION:
        raise S.DatasetError(
            f"{path}: built with dataset schema version {manifest.get('schema_version')!r}; "
            f"this foldcell reads version {S.SCHEMA_VERSION}. Rebuild it from its logs into a new directory."
        )
    missing = [k for k in ("sources", "counts", "commands") if not isinstance(manifest.get(k), (list, dict))]
    if missing or not all(isinstance(manifest["counts"].get(k), int) for k in ("episodes", "transitions", "labels")):
        raise S.DatasetError(f"{path}: unreadable manifest (missing or malformed {', '.join(missing) or 'counts'})")
    return manifest


NO_HASHES_NOTE = (
    "records no file hashes (written before foldcell recorded them), so the files' contents were not checked "
    "against it; the next build or label into it records them"
)


def content_problems(out: Path, manifest: dict) -> tuple[list[str], list[str], set[Path]]:
    """The manifest's own hash and every Parquet file's sha256 against it: (problems, notes, the
    files whose content differs)."""
    path = out / S.MANIFEST_FILE
    files = manifest.get(S.MANIFEST_FILES)
    if files is None:
        return [], [f"{path}: {NO_HASHES_NOTE}"], set()
    problems, corrupted = [], set()
    if not isinstance(files, dict):
        return [f"{path}: '{S.MANIFEST_FILES}' is not a mapping of file to sha256"], [], set()
    if manifest.get(S.MANIFEST_SHA256) != manifest_digest(manifest):
        problems.append(f"{path}: its content differs from its own {S.MANIFEST_SHA256} (edited or corrupted)")
    elif path.read_text() != manifest_text(manifest):
        problems.append(f"{path}: not byte for byte as foldcell writes it (edited or corrupted)")
    on_disk = {f.relative_to(out).as_posix(): f for f in parquet_files(out)}
    for rel, digest in sorted(files.items()):
        f = out / rel
        if rel not in on_disk:
            problems.append(f"{f}: listed in {S.MANIFEST_FILE} but missing")
        elif file_sha256(f) != digest:
            problems.append(
                f"{f}: content differs from its sha256 in {S.MANIFEST_FILE} (corrupted or modified after it was "
                "written)"
            )
            corrupted.add(f)
    for rel, f in on_disk.items():
        if rel not in files:
            problems.append(f"{f}: not listed in {S.MANIFEST_FILE} (added by something other than foldcell?)")
    return problems, [], corrupted


def require_intact(root: Path) -> None:
    """Refuse to write on top of a dataset whose files differ from its manifest: the new version
    would carry the damage on under fresh hashes."""
    manifest = load_manifest(root)
    if manifest is None:
        return
    problems = content_problems(root, manifest)[0]
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise S.DatasetError(
            f"{problems[0]}{more}; nothing was written: rebuild {root} from its logs into a new directory "
            f"(`python -m datasets validate {root}` lists every problem)"
        )


def manifest_text(manifest: dict) -> str:
    return json.dumps(manifest, indent=1, sort_keys=True)


def manifest_digest(manifest: dict) -> str:
    """The sha256 of the manifest's text without its own `manifest_sha256`."""
    return hashlib.sha256(
        manifest_text({k: v for k, v in manifest.items() if k != S.MANIFEST_SHA256}).encode()
    ).hexdigest()


# ---- output paths, locks, stale staging --------------------------------------------------------


def lock_path(out: Path) -> Path:
    """The lock file of dataset directory `out`: its sibling `.NAME.lock` (the directory itself is swapped)."""
    return out.parent / f".{out.name}.lock"


def lock_dataset(out: Path, shared: bool = False):
    """Hold `out` for writing (or, `shared`, for reading); refused naming the holder."""
    try:
        if not shared:
            out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise S.DatasetError(f"{out}: cannot create its directory {out.parent} ({err.strerror or err})") from None
    subject = (
        f"{out}: another process is writing this dataset"
        if shared
        else f"{out}: another process is writing or reading this dataset"
    )
    return acquire(lock_path(out), subject, shared=shared, error=S.DatasetError)


def own_staging(path: Path) -> bool:
    """Whether `path` is this process's own staging directory (a DAgger round builds and labels in it)."""
    m = STAGING.fullmatch(Path(path).name)
    return bool(m) and m["kind"] == "building" and int(m["pid"]) == os.getpid()


def output_path(out: Path, flag: str = "--out") -> Path:
    """`out` as an absolute path, a symbolic link resolved to its target (which is what gets
    written); refused if it is the current directory or holds it (it is replaced as a whole)."""
    given = out
    out = Path(os.path.abspath(out))
    if out.is_symlink():
        out = out.resolve()
    cwd = Path.cwd().resolve()
    real = out.resolve()
    if real == cwd or real in cwd.parents:
        raise S.DatasetError(
            f"{flag} {given}: is the current directory (or holds it); it is written as a whole, "
            f"so give it from outside, e.g. cd .. and {flag} {real.name or real}"
        )
    return out


def check_dataset_out(out: Path, flag: str = "--out") -> None:
    """`out` is new, an empty directory or a dataset; anything else is refused (and left as it is)."""
    if not out.exists() and not out.is_symlink():
        parent = next((p for p in out.parents if p.exists()), None)
        if parent is not None and not parent.is_dir():
            raise S.DatasetError(f"{flag} {out}: cannot be created: {parent} is not a directory")
        return
    expected = f"expected a new path, an empty directory or a dataset (with {S.MANIFEST_FILE}); it was left as it is"
    if not out.is_dir():
        raise S.DatasetError(f"{flag} {out}: exists and is not a directory; {expected}")
    if (out / S.MANIFEST_FILE).is_file():
        return
    from collect.recording.run_dir import RUN_FILE  # at call time: keeps omegaconf out of a build worker's start-up

    if (out / RUN_FILE).exists():
        raise S.DatasetError(
            f"{flag} {out}: is a collection run directory ({RUN_FILE}), not a dataset; "
            f"give it as a source and a new {flag} for the dataset"
        )
    if any(out.iterdir()):
        raise S.DatasetError(f"{flag} {out}: holds files but is not a dataset (no {S.MANIFEST_FILE}); {expected}")


def clean_stale(out: Path) -> list[str]:
    """Remove what stopped writers of `out` left beside it (the caller holds its lock): staging
    directories of dead processes, and an old version left by a swap; an old version with no
    dataset at `out` (a swap stopped half way) is put back. Returns what was done, in words."""
    done = []
    found = []
    for p in out.parent.iterdir() if out.parent.is_dir() else []:
        m = STAGING.fullmatch(p.name)
        if m and m["name"] == out.name and p.is_dir() and not p.is_symlink():
            pid = int(m["pid"])
            if pid != os.getpid() and alive(pid):
                continue  # not ours to touch (the lock says it is no writer of `out`, but be safe)
            found.append((m["kind"] != "old", p.name, p, m["kind"], pid))
    for _, _, p, kind, pid in sorted(found):  # an old version first: it may have to be put back
        if kind == "old" and not out.exists():
            os.replace(p, out)
            done.append(
                f"restored {out} from {p.name}: a write (pid {pid}) was stopped while swapping in a new version"
            )
        elif kind == "old":
            shutil.rmtree(p)
            done.append(
                f"removed {p}: the previous version of {out.name}, left by a write (pid {pid}) stopped after its swap"
            )
        else:
            shutil.rmtree(p)
            what = "an export" if kind == "exporting" else "a build, label or DAgger round"
            done.append(f"removed {p}: the staging directory of {what} (pid {pid}) that was stopped before it finished")
    for line in done:
        tqdm.write(line, file=sys.stderr)
    return done


def write_error(err: OSError, out: Path) -> str:
    """One line for a failed write of dataset `out` (the disk full, permissions, ...)."""
    code = err.errno if isinstance(err.errno, int) else None
    text = str(err)
    if code is None:
        m = re.search(r"\[errno (\d+)\]", text, re.IGNORECASE)
        code = int(m.group(1)) if m else None
    if code in (errno.ENOSPC, errno.EDQUOT) or "No space left" in text:
        what = "the disk is full (no space left on device)"
    elif code is not None:
        what = os.strerror(code)
    else:
        what = text.strip().splitlines()[0] if text.strip() else type(err).__name__
    where = f"writing {err.filename}" if getattr(err, "filename", None) else f"writing into {out.parent}"
    return f"{out}: {where}: {what}; the dataset there (if any) is unchanged and the partial new version was removed"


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
        "split": ep.metadata.get("split") or UNRECORDED,  # the manifest's, not a column of episodes.parquet
    }
    return table, episode


def episode_file(path: Path, digest: str, transitions_dir: Path) -> tuple[dict, str]:
    """Read one log and write its transitions file into `transitions_dir`: its `episodes.parquet`
    row (with its split and content hash) and the file's sha256. A file depends on its log alone, so the workers of
    a build may write them in any order."""
    try:
        table, episode = episode_tables(path, digest)
    except LogError as err:
        raise S.DatasetError(str(err)) from err
    episode["content_sha256"] = S.content_sha256(table)  # the manifest's too, not a column
    f = transitions_dir / f"{episode['episode_id']}.parquet"
    pq.write_table(table, f, **PARQUET_OPTIONS)
    return episode, file_sha256(f)  # hashed here, where the file was written: not again in the main process


def _episode_file(task: tuple[Path, str, Path]) -> tuple[dict, str]:
    return episode_file(*task)


def build(sources: list[Path], out: Path, command: list[str], strict: bool = False, workers: int = 1) -> dict:
    """Add the logs under `sources` to the dataset at `out` (created if missing).

    `sources` are files, run directories, globs and `@LIST` files (`expand_sources`). `out` must be
    new, an empty directory or a dataset; the build holds its lock throughout. `workers` > 1 hashes
    and reads the logs in that many processes; the dataset is byte for byte the same."""
    if workers < 1:
        raise S.DatasetError(f"workers={workers}: expected at least 1 process")
    out = Path(out)
    complete, partial = find_logs(expand_sources(sources))
    if partial and strict:
        raise S.DatasetError(
            "crashed (partial) logs: " + ", ".join(map(str, partial)) + "; complete their runs first (re-run collect)"
        )
    if own_staging(out):  # a DAgger round's build into its own staging directory: already held, never swapped
        return _build(complete, partial, out, command, workers)
    out = output_path(out)
    check_dataset_out(out)  # before anything is written
    with lock_dataset(out):
        check_dataset_out(out)
        clean_stale(out)
        check_dataset_out(out)  # a restored version is a dataset
        return _build(complete, partial, out, command, workers)


@contextlib.contextmanager
def _pool(workers: int, tasks: int):
    """A process pool for `tasks` tasks, or None (work in this process) where one process does."""
    if min(workers, tasks) <= 1:
        yield None
        return
    from collect.recording.workers import worker_pool  # at call time: only a parallel build needs it

    pool = worker_pool(min(workers, tasks))
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # a failed build stops at once, its staging still there


def _map(pool, fn, items: list, chunksize: int = 1, in_flight: int = 0):
    """`fn` over `items`, in their order, in the pool's workers or (no pool) here, lazily; with
    `in_flight`, at most that many tasks submitted at a time."""
    if pool is None:
        return map(fn, items)
    if in_flight:
        return _in_order(pool, fn, items, in_flight)
    return pool.map(fn, items, chunksize=chunksize)


def _in_order(pool, fn, items: list, in_flight: int):
    """`pool.map(fn, items)` with at most `in_flight` tasks submitted at a time: `pool.map` submits
    every task at once, and a build of 10,000 logs held 10,000 futures in the main process."""
    pending: collections.deque = collections.deque()
    todo = iter(items)
    for item in itertools.islice(todo, in_flight):
        pending.append(pool.submit(fn, item))
    while pending:
        result = pending.popleft().result()
        for item in itertools.islice(todo, 1):
            pending.append(pool.submit(fn, item))
        yield result


def _build(complete: list[Path], partial: list[Path], out: Path, command: list[str], workers: int = 1) -> dict:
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
    try:
        with staged(out) as tmp, _pool(workers, len(complete)) as pool:
            hashed = _map(pool, file_sha256, complete, chunksize=16)
            digests = dict(zip(complete, tqdm(hashed, total=len(complete), desc="hash", unit="log", leave=False)))
            new, skipped_dupes = [], 0
            for path in complete:
                if digests[path] in known:
                    skipped_dupes += 1
                    continue
                known.add(digests[path])
                new.append((path, digests[path], tmp / S.TRANSITIONS_DIR))
            # Only the small episode rows come back: each log's transitions are written by the
            # process that read it, so memory holds one episode per process, whatever the size.
            # The rows become Arrow batches as they come: as Python dicts they cost far more.
            batches, rows = [], []
            hashes = manifest.setdefault(S.MANIFEST_FILES, {})  # write_manifest keeps a hash it is given
            results = _map(pool, _episode_file, new, in_flight=IN_FLIGHT_PER_WORKER * workers)
            for episode, digest in tqdm(results, total=len(new), desc="build", unit="episode"):
                rows.append(episode)
                if len(rows) == EPISODE_BATCH:
                    batches.append(pa.RecordBatch.from_pylist(rows, schema=S.EPISODES))
                    rows = []
                hashes[f"{S.TRANSITIONS_DIR}/{episode['episode_id']}.parquet"] = digest
                manifest["sources"].append(
                    {
                        "path": episode["source"],
                        "sha256": episode["source_sha256"],
                        "episode_id": episode["episode_id"],
                        "transitions": episode["transitions"],
                        "split": episode["split"],
                        "content_sha256": episode["content_sha256"],
                    }
                )
            batches.append(pa.RecordBatch.from_pylist(rows, schema=S.EPISODES))
            table = _episodes_table(out, batches)
            manifest["sources"].sort(key=lambda s: s["episode_id"])
            for src in manifest["sources"]:  # a dataset built before foldcell recorded content hashes
                if "content_sha256" not in src:
                    file = tmp / S.TRANSITIONS_DIR / f"{src['episode_id']}.parquet"
                    src["content_sha256"] = S.content_sha256(S.read_table(file, columns=S.CONTENT_COLUMNS))
            (tmp / S.EPISODES_FILE).unlink(missing_ok=True)  # a link to the old version: replace, never modify
            pq.write_table(table, tmp / S.EPISODES_FILE)
            manifest["counts"]["episodes"] = table.num_rows
            manifest["counts"]["transitions"] = int(sum(table.column("transitions").to_pylist()))
            manifest["splits"] = manifest_splits(manifest)
            manifest["commands"].append(command)
            write_manifest(tmp, manifest, changed=[S.EPISODES_FILE])
    except OSError as err:
        raise S.DatasetError(write_error(err, out)) from err
    except BrokenProcessPool as err:
        raise S.DatasetError(
            f"{out}: a build worker process died ({err}; killed, or out of memory?); the dataset there (if any) is "
            "unchanged and the partial new version was removed"
        ) from None
    added = sum(b.num_rows for b in batches)
    return {"added": added, "already_present": skipped_dupes, "skipped_partial": len(partial), **manifest["counts"]}


def _episodes_table(out: Path, new: list[pa.RecordBatch]) -> pa.Table:
    """The dataset's episodes and the `new` ones as one table sorted by episode_id: one contiguous
    chunk, so its Parquet bytes are those of the same rows written in one go."""
    table = pa.Table.from_batches(new, schema=S.EPISODES)
    path = out / S.EPISODES_FILE
    if path.exists():
        old = S.read_table(path)
        if not old.schema.equals(S.EPISODES, check_metadata=False):
            raise S.DatasetError(
                f"{path}: schema differs from dataset schema v{S.SCHEMA_VERSION}; nothing was written "
                f"(`python -m datasets validate {out}` says more)"
            )
        table = pa.concat_tables([old.cast(S.EPISODES), table])
    return table.sort_by("episode_id").combine_chunks()


def manifest_splits(manifest: dict) -> list[str]:
    """The splits of a dataset's source logs (`unrecorded` for logs made before splits were)."""
    return sorted({src.get("split") or UNRECORDED for src in manifest["sources"]})


@contextlib.contextmanager
def staged(out: Path, source: Path | None = None):
    """A temporary sibling of `out` holding hard links to the files of `source` (default `out`);
    swapped into place as `out` when the block succeeds, deleted when it fails. Files are only
    ever added or replaced in it, never modified, so the links never alter the original.
    The caller holds the lock of `out`. Where `out` is this process's own staging directory
    already (a DAgger round's), the block writes into it directly."""
    source = out if source is None else source
    if source == out and own_staging(out):
        yield out
        return
    require_intact(source)
    tmp = out.with_name(f".{out.name}.building-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)  # this process's own, from an earlier failed write
    try:
        (tmp / S.TRANSITIONS_DIR).mkdir(parents=True)
        (tmp / S.LABELS_DIR).mkdir()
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


def write_manifest(root: Path, manifest: dict, changed=()) -> None:
    """Recount the labels, record the sha256 of every Parquet file and the manifest's own, and
    (re)write the manifest as a new file (the old one may be a link).

    A file the manifest already lists keeps its recorded hash (files are only ever added, never
    modified), unless it is named in `changed` (replaced by this write); every other is hashed."""
    manifest["counts"]["labels"] = count_labels(root)
    manifest[S.MANIFEST_FILES] = parquet_hashes(root, manifest.get(S.MANIFEST_FILES) or {}, set(changed))
    manifest.pop(S.MANIFEST_SHA256, None)
    manifest[S.MANIFEST_SHA256] = manifest_digest(manifest)
    path = root / S.MANIFEST_FILE
    path.unlink(missing_ok=True)
    path.write_text(manifest_text(manifest))


def parquet_files(root: Path) -> list[Path]:
    return (
        sorted(root.glob(f"{S.TRANSITIONS_DIR}/*.parquet"))
        + sorted(root.glob("*.parquet"))
        + sorted(root.glob(f"{S.LABELS_DIR}/*.parquet"))
    )


def parquet_hashes(root: Path, recorded: dict, changed: set[str]) -> dict[str, str]:
    out = {}
    for f in parquet_files(root):
        rel = f.relative_to(root).as_posix()
        out[rel] = recorded[rel] if rel in recorded and rel not in changed else file_sha256(f)
    return out


def count_labels(root: Path) -> int:
    total = 0
    for f in sorted((root / S.LABELS_DIR).glob("*.parquet")):
        try:
            total += pq.ParquetFile(f).metadata.num_rows
        except (OSError, ValueError, pa.ArrowException) as err:
            raise S.DatasetError(
                f"{f}: unreadable as Parquet ({str(err).strip().splitlines()[0] if str(err).strip() else err!r})"
            ) from None
    return total


def swap_into_place(tmp: Path, out: Path) -> None:
    """Replace `out` by the finished `tmp`: at every moment a complete dataset is at `out` or at
    `.NAME.old-PID` (which the next writer puts back if a stop left no dataset at `out`). An
    empty directory at `out` is replaced in one rename."""
    if out.is_dir() and not any(out.iterdir()):
        os.replace(tmp, out)  # rename(2) replaces an empty directory atomically
    elif out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out)
