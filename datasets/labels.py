"""Labels beside the observations: pick points, keypoints, fold pick/place pairs.

Every label row names its observation (episode_id, obs_index), its source (`oracle`, `human`,
`policy`), its labeller and its DAgger round. `add_labels` is the one way in — the oracle
labeller below and a human labelling tool both go through it: it validates the rows against the
dataset and writes them as a new file of `labels/`, atomically with the manifest.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from collect.cell import Observation, SimState
from collect.cell.camera import CameraInfo
from collect.cell.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES
from collect.compose import logged_cell_config, make_cell
from collect.policies.oracle import OracleAEPPolicy, OraclePolicy
from collect.recording.log import decode_depth, decode_png
from datasets import schema as S
from datasets.build import (
    clean_stale,
    load_manifest,
    lock_dataset,
    output_path,
    own_staging,
    staged,
    write_error,
    write_manifest,
)


def _observation_index(out: Path) -> dict[str, tuple[int, int, int]]:
    """episode_id -> (observations in it, width, height)."""
    eps = S.read_table(out / S.EPISODES_FILE, columns=["episode_id", "transitions", "width", "height"]).to_pylist()
    return {e["episode_id"]: (e["transitions"] + 1, e["width"], e["height"]) for e in eps}


def check_rows(out: Path, rows: list[dict]) -> pa.Table:
    """The rows as a LABELS table, or a DatasetError naming the first bad row and field."""
    index = _observation_index(out)
    for i, r in enumerate(rows):
        where = f"label {i} ({r.get('episode_id')}, obs {r.get('obs_index')})"
        if r.get("kind") not in S.LABEL_KINDS:
            raise S.DatasetError(f"{where}: kind={r.get('kind')!r}; expected one of {S.LABEL_KINDS}")
        if r.get("source") not in S.LABEL_SOURCES:
            raise S.DatasetError(f"{where}: source={r.get('source')!r}; expected one of {S.LABEL_SOURCES}")
        if r.get("episode_id") not in index or not 0 <= int(r.get("obs_index", -1)) < index[r["episode_id"]][0]:
            raise S.DatasetError(f"{where}: no such observation in {out}")
        _, w, h = index[r["episode_id"]]
        points = [("u", "v")] + ([("u2", "v2")] if r["kind"] == "fold" else [])
        for a, b in points:
            u, v = r.get(a), r.get(b)
            if not S.point_in_image(u, v, w, h):
                raise S.DatasetError(
                    f"{where}: point {a},{b}=({u}, {v}) outside the {w}x{h} image; expected {S.image_range(w, h)}"
                )
        if r["kind"] == "keypoint" and r.get("keypoint_name") not in KEYPOINT_CLASSES:
            raise S.DatasetError(
                f"{where}: keypoint_name={r.get('keypoint_name')!r}; expected one of {list(KEYPOINT_NAMES)}"
            )
    return pa.Table.from_pylist(rows, schema=S.LABELS)


def writing(out: Path):
    """Hold dataset `out` for writing (refused naming another writer), with what stopped writers
    left beside it cleaned up; a DAgger round's own staging directory is already held."""

    out = Path(out)
    if own_staging(out):
        return contextlib.nullcontext(out)
    out = output_path(out, flag="dataset")
    if not (out / S.MANIFEST_FILE).is_file():
        raise S.DatasetError(f"{out}: not a dataset (no {S.MANIFEST_FILE})")

    @contextlib.contextmanager
    def held():
        with lock_dataset(out):
            clean_stale(out)
            yield out

    return held()


def add_labels(out: Path, rows: list[dict], name: str, census: dict | None = None) -> Path:
    """Validate and add label rows as `labels/<name>-<content hash>.parquet`; returns that path.
    `census` (what a labeller counted, e.g. why observations got no pick) goes into the manifest's
    `label_census` with the file's name."""
    with writing(out) as out:
        manifest = load_manifest(out)
        if manifest is None:
            raise S.DatasetError(f"{out}: not a dataset (no {S.MANIFEST_FILE})")
        table = check_rows(out, rows)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        data = sink.getvalue().to_pybytes()
        fname = f"{name}-{hashlib.sha256(data).hexdigest()[:12]}.parquet"

        try:
            with staged(out) as tmp:
                if not (tmp / S.LABELS_DIR / fname).exists():  # the same labels again: the file is already there
                    (tmp / S.LABELS_DIR / fname).write_bytes(data)
                if census is not None:
                    manifest.setdefault("label_census", []).append({"file": fname, **census})
                write_manifest(tmp, manifest)
        except OSError as err:
            raise S.DatasetError(write_error(err, out)) from err
    return out / S.LABELS_DIR / fname


def labelled(out: Path, source: str, labeler: str) -> set[tuple[str, int]]:
    """Observations that already carry labels of this source and labeller."""
    done = set()
    for f in sorted((Path(out) / S.LABELS_DIR).glob("*.parquet")):
        for r in S.read_table(f, columns=["episode_id", "obs_index", "source", "labeler"]).to_pylist():
            if r["source"] == source and r["labeler"] == labeler:
                done.add((r["episode_id"], r["obs_index"]))
    return done


def label_queue(
    out: Path, kind: str, source: str = "human", episode_ids: Iterable[str] | None = None
) -> list[tuple[str, int]]:
    """(episode_id, obs_index) of every observation, in `iter_observations`' order, that has no
    label of `kind` from `source` (by any labeller): what a labelling session serves, and where a
    re-run resumes. Reads no images; an episode with no transition has no observation to label."""
    out = Path(out)
    done = set()
    for f in sorted((out / S.LABELS_DIR).glob("*.parquet")):
        for r in S.read_table(f, columns=["episode_id", "obs_index", "kind", "source"]).to_pylist():
            if r["kind"] == kind and r["source"] == source:
                done.add((r["episode_id"], r["obs_index"]))
    wanted = None if episode_ids is None else set(episode_ids)
    queue = []
    for e in S.read_table(out / S.EPISODES_FILE, columns=["episode_id", "transitions"]).to_pylist():
        if (wanted is None or e["episode_id"] in wanted) and e["transitions"] > 0:
            queue += [(e["episode_id"], k) for k in range(e["transitions"] + 1) if (e["episode_id"], k) not in done]
    return queue


def iter_observations(out: Path, episode_ids: Iterable[str] | None = None):
    """(episode row, obs_index, rgb PNG, depth bytes, vertices bytes, keypoint px, keypoint visible)."""
    out = Path(out)
    wanted = None if episode_ids is None else set(episode_ids)
    for e in S.read_table(out / S.EPISODES_FILE).to_pylist():
        if wanted is not None and e["episode_id"] not in wanted:
            continue
        t = S.read_table(out / S.TRANSITIONS_DIR / f"{e['episode_id']}.parquet").to_pylist()
        for row in t:
            yield (
                e,
                row["step"],
                row["obs_rgb"],
                row["obs_depth"],
                row["obs_vertices"],
                row["obs_keypoints_px"],
                row["obs_keypoints_visible"],
            )
        if t:
            last = t[-1]
            yield (
                e,
                last["step"] + 1,
                last["next_rgb"],
                last["next_depth"],
                last["next_vertices"],
                last["next_keypoints_px"],
                last["next_keypoints_visible"],
            )


def keypoint_rows(episode_id: str, k: int, kp_px, kp_visible, round_: int, labeler: str) -> list[dict]:
    """Keypoint labels from the mesh's keypoint vertices, visible ones only."""
    rows = []
    for j, name in enumerate(KEYPOINT_NAMES):
        u, v = kp_px[2 * j], kp_px[2 * j + 1]
        if kp_visible[j]:
            rows.append(
                {
                    "episode_id": episode_id,
                    "obs_index": k,
                    "kind": "keypoint",
                    "u": u,
                    "v": v,
                    "keypoint_class": KEYPOINT_CLASSES[name],
                    "keypoint_name": name,
                    "visible": True,
                    "source": "oracle",
                    "labeler": labeler,
                    "round": round_,
                }
            )
    return rows


def label_with_actions(
    out: Path, kind: str = "fold", round_: int = 0, labeler: str | None = None, episode_ids=None
) -> dict:
    """Label each observation with the action a demonstration took from it: every `fold`
    transition gives a fold pick/place pair (`kind="fold"`, LP0LP1's labels from fold
    demonstrations), every flattening one a pick (`kind="pick"`). The source is the demonstrator:
    `oracle` for the simulated ones, `human` for a person, else `policy`."""
    if kind not in ("fold", "pick"):
        raise S.DatasetError(f"--kind={kind!r}: expected fold or pick for labels from actions")
    out = Path(out)
    labeler = labeler or f"actions-{kind}"
    primitive = "fold" if kind == "fold" else "flatten"
    rows: list[dict] = []
    done = {(e, k) for src in S.LABEL_SOURCES for e, k in labelled(out, src, labeler)}
    wanted = None if episode_ids is None else set(episode_ids)
    for f in sorted((out / S.TRANSITIONS_DIR).glob("*.parquet")):
        for r in pq.read_table(
            f, columns=["episode_id", "step", "primitive", "policy", "pick_u", "pick_v", "place_u", "place_v"]
        ).to_pylist():
            if (
                r["primitive"] != primitive
                or (r["episode_id"], r["step"]) in done
                or (wanted is not None and r["episode_id"] not in wanted)
            ):
                continue
            source = "oracle" if "oracle" in r["policy"] else "human" if "human" in r["policy"] else "policy"
            row = {
                "episode_id": r["episode_id"],
                "obs_index": r["step"],
                "kind": kind,
                "u": r["pick_u"],
                "v": r["pick_v"],
                "source": source,
                "labeler": labeler,
                "round": round_,
                "visible": True,
            }
            if kind == "fold":
                row.update(u2=r["place_u"], v2=r["place_v"])
            rows.append(row)
    path = add_labels(out, rows, f"{labeler}-r{round_}") if rows else None
    return {"labels": len(rows), "file": str(path) if path else None}


# The privileged labellers: the keypoints the mesh shows, and a pick. `oracle`: ORACLE's own pick
# (for its own pull); `oracle_aep`: the picks that are best under AEP's place (LP0AP1's place rule).
ORACLE_LABELERS = ("oracle", "oracle_aep")
NO_PRIVILEGED_STATE = "no privileged state (a real-cell observation)"


def label_with_oracle(out: Path, round_: int = 0, labeler: str = "oracle", episode_ids=None) -> dict:
    """Label every observation not yet labelled by this labeller from the privileged state: the
    visible keypoints, and pick points (`labeler`: one of ORACLE_LABELERS). (Fold pairs come from
    folding demonstrations.) The result's `census` counts observations, pick labels per observation
    and why an observation got no pick; it is kept in the manifest's `label_census`.

    Holds the dataset's lock from reading what is labelled to writing the new labels."""
    if labeler not in ORACLE_LABELERS:
        raise S.DatasetError(f"labeler={labeler!r}: expected one of {ORACLE_LABELERS}")
    with writing(out) as out:
        return _label_with_oracle(out, round_, labeler, episode_ids)


def _label_with_oracle(out: Path, round_: int, labeler: str, episode_ids) -> dict:
    Teacher = OracleAEPPolicy if labeler == "oracle_aep" else OraclePolicy
    out = Path(out)
    done = labelled(out, "oracle", labeler)
    rows: list[dict] = []
    teachers: dict = {}
    no_pick: collections.Counter = collections.Counter()
    picks_per_obs: collections.Counter = collections.Counter()
    todo = [o for o in iter_observations(out, episode_ids) if (o[0]["episode_id"], o[1]) not in done]
    for e, k, png, depth_raw, verts_raw, kp_px, kp_vis in tqdm(todo, desc=f"label {labeler}", unit="obs"):
        if verts_raw is None:
            no_pick[NO_PRIVILEGED_STATE] += 1
            continue
        cell_cfg = e["cell"]
        if cell_cfg not in teachers:
            cell = make_cell(
                logged_cell_config(json.loads(cell_cfg)) if cell_cfg else {}
            )  # rebuilds the logged garment: the template the oracle needs
            teachers[cell_cfg] = Teacher.for_cell(cell)
            _ = cell.perception  # measured while the renderer is open
            cell.close()
        teacher = teachers[cell_cfg]
        cam = CameraInfo(
            e["width"],
            e["height"],
            np.array(e["camera_K"]).reshape(3, 3),
            np.array(e["world_from_camera"]).reshape(4, 4),
        )
        perception = (teacher.oracle if labeler == "oracle_aep" else teacher).cell.perception
        obs = Observation(
            rgb=decode_png(png),
            depth=decode_depth(depth_raw, e["height"], e["width"]),
            camera=cam,
            perception=perception,
            tool_position=np.zeros(3),
            tool_quaternion=np.array([0.0, 1.0, 0.0, 0.0]),
            gripper_closed=False,
            time=0.0,
        )
        vertices = np.frombuffer(verts_raw, "<f8").reshape(-1, 3)
        ids = dict(zip(KEYPOINT_NAMES, e["keypoint_vertex_ids"]))
        state = SimState(vertices, ids, np.array(kp_px).reshape(5, 2), np.array(kp_vis, bool), 0)
        teacher.reset(np.random.default_rng([round_, k]))
        if labeler == "oracle_aep":
            chosen, reason = teacher.pick_labels(obs, state)
            points = [c.pick_px for c in chosen]
        else:
            action = teacher.act(obs, state)
            points, reason = ([action.pick_px], None) if action.pick_px is not None else ([], "ORACLE gave no pick")
        if reason:
            no_pick[reason] += 1
        picks_per_obs[len(points)] += 1
        base = {
            "episode_id": e["episode_id"],
            "obs_index": k,
            "source": "oracle",
            "labeler": labeler,
            "round": round_,
            "visible": True,
        }
        rows += [{**base, "kind": "pick", "u": float(u), "v": float(v)} for u, v in points]
        rows += keypoint_rows(e["episode_id"], k, kp_px, kp_vis, round_, labeler)
    census = {
        "labeler": labeler,
        "round": round_,
        "observations": len(todo),
        "pick_labels": sum(n * c for n, c in picks_per_obs.items()),
        "pick_labels_per_observation": {str(n): c for n, c in sorted(picks_per_obs.items())},
        "no_pick": dict(sorted(no_pick.items())),
    }
    path = add_labels(out, rows, f"{labeler}-r{round_}", census=census) if todo else None
    skipped = no_pick[NO_PRIVILEGED_STATE]
    return {
        "observations": len(todo) - skipped,
        "labels": len(rows),
        "skipped_no_privileged_state": skipped,
        "census": census,
        "file": str(path) if path else None,
    }
