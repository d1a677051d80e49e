"""Episode logs on real MCAP files written from the real sim."""

import errno
import hashlib
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from collect import primitives
from collect.collector import collect_episode
from collect.config import PrimitiveConfig
from collect.log import EpisodeWriter, LogError, read_episode
from collect.policies import RandomPolicy

SPEC = {"seed": 3, "primitives": {**PrimitiveConfig(crumple_drops=2).__dict__}, "policy": {"_target_": "collect.policies.RandomPolicy.for_cell"}, "cell": {}, "stop_at_flat": True}


@pytest.fixture(scope="module")
def logged(cell, tmp_path_factory):
    """A 4-transition RAND episode logged from the sim, with the observations the policy saw."""
    path = tmp_path_factory.mktemp("log") / "episode-000000.mcap"
    policy = RandomPolicy.for_cell(cell)
    seen = []
    real_observe = cell.observe

    def recording_observe():
        obs = real_observe()
        seen.append(obs)
        return obs

    cell.observe = recording_observe  # record what the cell returned; the cell itself is real
    try:
        summary = collect_episode(cell, policy, SPEC, 0, 4, path)
    finally:
        del cell.observe
    return path, summary, seen


def test_every_transition_is_recoverable_from_the_file(logged):
    path, summary, seen = logged
    ep = read_episode(path)
    assert ep.complete and len(ep.steps) == summary["transitions"] == 4
    assert ep.metadata["seed"] == "3" and ep.metadata["policy_name"] == "rand" and "git_commit" in ep.metadata
    changed = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=Path(__file__).parent).returncode
    assert ep.metadata["git_dirty"] == {0: "false", 1: "true"}.get(changed, "unknown")  # the code that ran is the commit's, or not
    for step in ep.steps:
        before, after = seen[step.index], seen[step.index + 1]
        np.testing.assert_array_equal(step.observation.rgb, before.rgb)  # PNG is lossless
        np.testing.assert_array_equal(step.next_observation.rgb, after.rgb)
        assert np.abs(step.observation.depth - before.depth).max() <= 0.00051  # millimetre depth
        np.testing.assert_allclose(step.observation.camera.intrinsics, before.camera.intrinsics)
        np.testing.assert_allclose(step.observation.camera.world_from_camera, before.camera.world_from_camera)
        assert step.observation.time == pytest.approx(before.time, abs=1e-9)
        assert step.action["primitive"] == "flatten" and len(step.action["pick_px"]) == 2
        assert step.record["coverage_before_px"] > 0 and "flags" in step.record
        assert step.observation.sim["vertices"].shape == (150, 3)
        assert len(step.observation.sim["keypoints"]["pixels"]) == 5


def test_standard_mcap_reader_reads_summary_and_indexes(logged):
    path, _, _ = logged
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes and summary.statistics.message_count > 0
        topics = {c.topic for c in summary.channels.values()}
        assert {"/camera/rgb", "/camera/depth", "/camera/calibration", "/tf", "/action", "/step", "/sim/vertices"} <= topics
        schemas = {s.name for s in summary.schemas.values()}
        assert {"foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransforms"} <= schemas
        steps = list(reader.iter_messages(topics=["/step"]))
        assert len(steps) == 4


def test_the_step_schema_lists_every_field_of_the_step_records(logged):
    """The foldcell.Step JSON schema in the file describes what the collector writes on /step."""
    import json

    path, _, _ = logged
    with open(path, "rb") as f:
        reader = make_reader(f)
        schema = next(s for s in reader.get_summary().schemas.values() if s.name == "foldcell.Step")
        records = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/step"])]
    props = json.loads(schema.data)["properties"]
    assert records and all(set(r) <= set(props) for r in records), sorted(set().union(*records) - set(props))
    assert props["true_coverage_before_px"]["type"] == props["true_coverage_after_px"]["type"] == ["integer", "null"]
    assert all(isinstance(r["true_coverage_before_px"], int) and isinstance(r["true_coverage_after_px"], int) for r in records)  # sim: known


def test_a_truncated_part_file_is_salvaged_to_its_complete_steps(logged, tmp_path):
    path, _, _ = logged
    data = path.read_bytes()
    # Cut the file inside the last step's chunk: as if the writer died while writing it.
    with open(path, "rb") as f:
        chunks = sorted(ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes)
    part = tmp_path / "episode-000000.mcap.part"
    part.write_bytes(data[: chunks[-1] + 100])
    ep = read_episode(part)
    assert not ep.complete and len(ep.steps) == 3
    with pytest.raises(LogError, match="crashed .* salvage=True"):
        read_episode(part, salvage=False)


def test_corrupt_and_foreign_files_are_named_in_the_error(tmp_path, logged):
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="broken.mcap: not a readable MCAP episode log"):
        read_episode(bad)
    path, _, _ = logged
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # lost its footer but still named complete
    with pytest.raises(LogError, match="cut.mcap"):
        read_episode(cut)


def test_an_unknown_log_schema_version_is_refused(cell, tmp_path):
    w = EpisodeWriter(tmp_path / "future.mcap", {"log_schema_version": "99"})
    w.write_observation(0, cell.observe())
    w.close()
    with pytest.raises(LogError, match=r"future.mcap: log schema version '99'; this foldcell reads version 1"):
        read_episode(tmp_path / "future.mcap")


def test_disk_full_leaves_only_the_part_file(cell, tmp_path):
    target = tmp_path / "episode-000000.mcap"
    os.symlink("/dev/full", tmp_path / "episode-000000.mcap.part")  # every write: ENOSPC
    with pytest.raises(OSError) as err:
        collect_episode(cell, RandomPolicy.for_cell(cell), SPEC, 0, 2, target)
    assert err.value.errno == errno.ENOSPC
    assert not target.exists()
