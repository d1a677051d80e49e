"""Dataset build, info and validate on real logs collected from the sim."""

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datasets import schema as S
from datasets.build import build, write_manifest
from datasets.validate import info, validate

ROOT = Path(__file__).resolve().parents[2]


def digests(d: Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*.parquet"))}


def test_build_is_complete_deterministic_and_incremental(run_dir, tmp_path):
    logs = sorted((run_dir / "episodes").glob("*.mcap"))
    once = tmp_path / "once"
    r = build([run_dir], once, ["test"])
    assert r["added"] == len(logs) and r["transitions"] == 7
    t = pq.read_table(once / S.TRANSITIONS_DIR)
    assert t.num_rows == 7 and t.schema.equals(S.TRANSITIONS, check_metadata=False)
    assert set(t.column("policy").to_pylist()) == {"rand"}
    # The images are the log's own PNG bytes, not re-encoded.
    from collect.recording.log import read_episode

    ep = read_episode(logs[0])
    eid = hashlib.sha256(logs[0].read_bytes()).hexdigest()[:16]
    first = pq.read_table(once / S.TRANSITIONS_DIR / f"{eid}.parquet").to_pylist()[0]
    assert (
        first["obs_rgb"] == ep.steps[0].observation.rgb_png
        and first["next_depth"] == ep.steps[0].next_observation.depth_u16
    )

    inc = tmp_path / "inc"
    build([logs[0]], inc, ["test"])
    before = digests(inc)
    r = build([run_dir], inc, ["test"])
    assert r["added"] == len(logs) - 1 and r["already_present"] == 1
    after = digests(inc)
    assert {k: v for k, v in after.items() if k in before and k.startswith("transitions")} == {
        k: v for k, v in before.items() if k.startswith("transitions")
    }
    assert after == digests(once)  # same logs, same bytes, however they were added
    assert validate(inc) == []
    assert info(inc)["counts"] == {"episodes": 3, "transitions": 7, "labels": 0}


def test_each_source_records_its_content_hash_and_an_older_dataset_gets_them_on_its_next_build(run_dir, tmp_path):
    from datasets.torch_data import InverseDynamicsDataset

    logs = sorted((run_dir / "episodes").glob("*.mcap"))
    ds = tmp_path / "ds"
    build(logs[:2], ds, ["test"])
    sources = json.loads((ds / S.MANIFEST_FILE).read_text())["sources"]
    tables = {s["episode_id"]: pq.read_table(ds / S.TRANSITIONS_DIR / f"{s['episode_id']}.parquet") for s in sources}
    content = {s["episode_id"]: s["content_sha256"] for s in sources}
    assert content == {e: S.content_sha256(t) for e, t in tables.items()} and len(set(content.values())) == 2
    eid, table = next(iter(tables.items()))
    other_id = table.set_column(0, "episode_id", pa.array(["0" * 16] * table.num_rows))
    assert S.content_sha256(other_id) == content[eid]  # the id is not content
    moved = table.set_column(table.schema.get_field_index("pick_u"), "pick_u", pa.array([1.0] * table.num_rows))
    assert S.content_sha256(moved) != content[eid]

    m = json.loads((ds / S.MANIFEST_FILE).read_text())
    for s in m["sources"]:
        del s["content_sha256"]  # as written before foldcell recorded them
    write_manifest(ds, m)
    assert InverseDynamicsDataset(ds).index.content is None  # training falls back to the ids
    build(logs, ds, ["test"])
    sources = json.loads((ds / S.MANIFEST_FILE).read_text())["sources"]
    backfilled = {s["episode_id"]: s["content_sha256"] for s in sources if s["episode_id"] in content}
    assert len(sources) == 3 and backfilled == content
    assert InverseDynamicsDataset(ds).index.content == {s["episode_id"]: s["content_sha256"] for s in sources}
    assert validate(ds) == []


def test_partial_logs_are_skipped_or_refused(run_dir, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(run_dir / "episodes", src)
    data = (src / "episode-000000.mcap").read_bytes()
    (src / "episode-000009.mcap.part").write_bytes(data[: len(data) // 2])
    r = build([src], tmp_path / "ds", ["test"])
    assert r["skipped_partial"] == 1 and r["episodes"] == 3
    with pytest.raises(S.DatasetError, match=r"crashed \(partial\) logs: .*episode-000009.mcap.part"):
        build([src], tmp_path / "strict", ["test"], strict=True)
    assert not (tmp_path / "strict").exists()


def test_a_corrupt_log_fails_the_build_and_keeps_the_good_dataset(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    good = digests(ds)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 100)
    with pytest.raises(S.DatasetError, match="bad.mcap"):
        build([bad], ds, ["test"])
    assert digests(ds) == good and validate(ds) == []
    assert not list(tmp_path.glob(".ds.building-*"))


def test_validate_reports_each_problem_with_its_file(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    manifest = json.loads((ds / S.MANIFEST_FILE).read_text())
    eid = manifest["sources"][0]["episode_id"]
    import pyarrow as pa

    labels = pa.Table.from_pylist(
        [
            {
                "episode_id": eid,
                "obs_index": 0,
                "kind": "pick",
                "u": 700.0,
                "v": 10.0,
                "source": "human",
                "labeler": "x",
                "round": 0,
            },
            {
                "episode_id": eid,
                "obs_index": 99,
                "kind": "pick",
                "u": 10.0,
                "v": 10.0,
                "source": "human",
                "labeler": "x",
                "round": 0,
            },
        ],
        schema=S.LABELS,
    )
    pq.write_table(labels, ds / S.LABELS_DIR / "bad.parquet")
    problems = validate(ds)
    assert any("bad.parquet: row 0 label point (700.0, 10.0) lies outside the 640x360 image" in p for p in problems)
    assert any("bad.parquet: row 1 points at observation 99" in p for p in problems)
    assert any("counts 0 labels, the tables hold 2" in p for p in problems)
    r = subprocess.run(
        [sys.executable, "-m", "datasets", "validate", str(ds)], cwd=ROOT, capture_output=True, text=True
    )
    assert r.returncode == 1 and "problem(s)" in r.stderr


def test_validate_checks_v_as_well_as_u_of_every_point(run_dir, tmp_path):
    """Both coordinates of a point lie on the image: a v off the bottom is reported as u off the side is."""
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    eid = json.loads((ds / S.MANIFEST_FILE).read_text())["sources"][0]["episode_id"]
    import pyarrow as pa

    base = {"episode_id": eid, "obs_index": 0, "source": "human", "labeler": "x", "round": 0}
    labels = pa.Table.from_pylist(
        [
            {**base, "kind": "pick", "u": 10.0, "v": 400.0},  # v past the 360-row image
            {**base, "kind": "fold", "u": 10.0, "v": 10.0, "u2": 20.0, "v2": 359.5},  # v2 on the edge: outside
            {**base, "kind": "fold", "u": 10.0, "v": 10.0, "u2": None, "v2": 20.0},  # half a point
            {**base, "kind": "pick", "u": 639.0, "v": 359.0},  # the last pixel: fine
        ],
        schema=S.LABELS,
    )
    pq.write_table(labels, ds / S.LABELS_DIR / "bad.parquet")
    f = ds / S.TRANSITIONS_DIR / f"{eid}.parquet"
    t = pq.read_table(f)
    pick_v = t.column("pick_v").to_pylist()
    pick_v[0] = 360.0
    t = t.set_column(t.schema.get_field_index("pick_v"), "pick_v", pa.array(pick_v, pa.float64()))
    f.unlink()
    pq.write_table(t, f)
    # As a writer would: the changed file's content hash recorded (validate reports any other change).
    write_manifest(ds, json.loads((ds / S.MANIFEST_FILE).read_text()), changed=[f"{S.TRANSITIONS_DIR}/{f.name}"])
    problems = validate(ds)
    assert any("bad.parquet: row 0 label point (10.0, 400.0) lies outside the 640x360 image" in p for p in problems)
    assert any("bad.parquet: row 1 label point (20.0, 359.5) lies outside" in p for p in problems)
    assert any("bad.parquet: row 2 label point (None, 20.0) lies outside" in p for p in problems)
    assert not any("bad.parquet: row 3 " in p for p in problems)
    assert any(
        f"{eid}.parquet: row 0 pick_u,pick_v=(" in p and ", 360.0) outside the 640x360 image" in p for p in problems
    )
    assert not any("place_u,place_v" in p for p in problems)


def test_a_dataset_of_another_schema_version_is_refused(run_dir, tmp_path):
    ds = tmp_path / "ds"
    build([run_dir], ds, ["test"])
    m = json.loads((ds / S.MANIFEST_FILE).read_text())
    m["schema_version"] = 0
    (ds / S.MANIFEST_FILE).write_text(json.dumps(m))
    with pytest.raises(S.DatasetError, match="built with dataset schema version 0; this foldcell reads version 1"):
        build([run_dir], ds, ["test"])
