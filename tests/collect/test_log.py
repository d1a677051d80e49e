"""Episode logs on real MCAP files written from the real sim."""

import errno
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from collect.cell.config import PrimitiveConfig
from collect.policies.baselines import RandomPolicy
from collect.recording.collector import collect_episode
from collect.recording.log import (
    EpisodeWriter,
    LogError,
    decode_png,
    episode_summary,
    read_episode,
    read_rgb_png,
)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
V1_RUN = FIXTURES / "log-v1"  # a 2-transition RAND run at 160x90, written by foldcell's version-1 (all-JSON) writer
V1_LOG = V1_RUN / "episodes" / "episode-000000.mcap"

SPEC = {
    "seed": 3,
    "primitives": {**PrimitiveConfig(crumple_drops=2).__dict__},
    "policy": {"_target_": "collect.policies.baselines.RandomPolicy.for_cell"},
    "cell": {},
    "stop_at_flat": True,
    "split": "train",
}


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
    assert ep.metadata["git_dirty"] == {0: "false", 1: "true"}.get(
        changed, "unknown"
    )  # the code that ran is the commit's, or not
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
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        topics = {c.topic for c in summary.channels.values()}
        assert {
            "/camera/rgb",
            "/camera/depth",
            "/camera/calibration",
            "/tf",
            "/action",
            "/step",
            "/sim/vertices",
        } <= topics
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        for name in (
            "foxglove.CompressedImage",
            "foxglove.RawImage",
            "foxglove.CameraCalibration",
            "foxglove.FrameTransforms",
        ):
            assert schemas[name] == "protobuf"
        assert schemas["foldcell.Step"] == schemas["foldcell.Action"] == "jsonschema"
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert encodings["/camera/rgb"] == encodings["/tf"] == "protobuf" and encodings["/step"] == "json"
        steps = list(reader.iter_messages(topics=["/step"]))
        assert len(steps) == 4


def test_protobuf_channels_decode_from_the_schemas_in_the_file(logged):
    """What a viewer does: build the message types from the file's FileDescriptorSets (no foldcell code)."""
    from mcap_protobuf.decoder import DecoderFactory

    path, _, seen = logged
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(
            topics=["/camera/rgb", "/camera/depth", "/camera/calibration", "/tf"]
        ):
            msgs.setdefault(channel.topic, {})[message.sequence] = decoded
    o0 = seen[0]
    h, w = o0.rgb.shape[:2]
    rgb, depth, cal, tf = (
        msgs["/camera/rgb"][0],
        msgs["/camera/depth"][0],
        msgs["/camera/calibration"][0],
        msgs["/tf"][0],
    )
    assert rgb.format == "png" and rgb.frame_id == "overhead" and rgb.data[:8] == b"\x89PNG\r\n\x1a\n"
    assert (depth.encoding, depth.width, depth.height, depth.step, len(depth.data)) == ("16UC1", w, h, 2 * w, 2 * w * h)
    assert (
        rgb.timestamp.seconds * 10**9 + rgb.timestamp.nanos
        == int(round(o0.time * 1e9))
        == depth.timestamp.ToNanoseconds()
    )
    np.testing.assert_array_equal(np.array(cal.K).reshape(3, 3), o0.camera.intrinsics)
    assert (cal.width, cal.height, cal.distortion_model, list(cal.D)) == (w, h, "plumb_bob", [0.0] * 5)
    frames = {t.child_frame_id: t for t in tf.transforms}
    assert {t.parent_frame_id for t in tf.transforms} == {"world"} and set(frames) == {"tool", "overhead"}
    cam = frames["overhead"].translation
    np.testing.assert_allclose([cam.x, cam.y, cam.z], o0.camera.world_from_camera[:3, 3])
    tool = frames["tool"]
    np.testing.assert_allclose([tool.translation.x, tool.translation.y, tool.translation.z], o0.tool_position)
    np.testing.assert_allclose([tool.rotation.w, tool.rotation.x, tool.rotation.y, tool.rotation.z], o0.tool_quaternion)
    assert sorted(msgs["/camera/rgb"]) == list(range(5)) and list(msgs["/camera/calibration"]) == [0]


def test_the_camera_pose_survives_the_transform_on_tf(cell):
    """world_from_camera -> (translation, quaternion) on /tf -> the matrix again: exact for the
    cell's overhead camera, to rounding for any other rotation."""
    from collect.recording.log import matrix_from_pose, quaternion_from_matrix

    pose = cell.observe().camera.world_from_camera
    np.testing.assert_array_equal(matrix_from_pose(pose[:3, 3], quaternion_from_matrix(pose[:3, :3])), pose)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        r = q * np.sign(np.linalg.det(q))  # a proper rotation
        np.testing.assert_allclose(matrix_from_pose([0, 0, 0], quaternion_from_matrix(r))[:3, :3], r, atol=1e-12)


def test_the_same_episode_gives_the_same_bytes(cell, tmp_path):
    """No wall clock, random id or process state in the file: two runs of one episode are byte-identical."""
    a, b = tmp_path / "a" / "episode-000000.mcap", tmp_path / "b" / "episode-000000.mcap"
    for p in (a, b):
        p.parent.mkdir()
        collect_episode(cell, RandomPolicy.for_cell(cell), SPEC, 0, 2, p)
    assert a.read_bytes() == b.read_bytes()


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
    assert all(
        isinstance(r["true_coverage_before_px"], int) and isinstance(r["true_coverage_after_px"], int) for r in records
    )  # sim: known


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
    with pytest.raises(LogError, match=r"future.mcap: log schema version '99'; this foldcell reads versions 1 and 2"):
        read_episode(tmp_path / "future.mcap")
    with pytest.raises(LogError, match=r"future.mcap: log schema version '99'"):
        episode_summary(tmp_path / "future.mcap")


def test_disk_full_leaves_only_the_part_file(cell, tmp_path):
    target = tmp_path / "episode-000000.mcap"
    os.symlink("/dev/full", tmp_path / "episode-000000.mcap.part")  # every write: ENOSPC
    with pytest.raises(OSError) as err:
        collect_episode(cell, RandomPolicy.for_cell(cell), SPEC, 0, 2, target)
    assert err.value.errno == errno.ENOSPC
    assert not target.exists()


def test_version_1_logs_read_inspect_and_build_into_a_dataset(tmp_path):
    """A log of foldcell's first (all-JSON) format, kept as written: every reader still takes it."""
    from collect.recording.inspection import inspect_run
    from datasets.build import build
    from datasets.validate import validate

    ep = read_episode(V1_LOG)
    assert ep.complete and ep.metadata["log_schema_version"] == "1" and len(ep.steps) == 2
    o = ep.steps[0].observation
    assert o.rgb.shape == (90, 160, 3) and o.depth.shape == (90, 160) and 0.5 < float(np.median(o.depth)) < 1.0
    assert o.camera.world_from_camera[2, 3] == pytest.approx(0.777) and o.tool_quaternion.shape == (4,)
    assert ep.steps[1].observation is ep.steps[0].next_observation and o.sim["vertices"].shape[1] == 3
    assert read_rgb_png(V1_LOG, 0) == o.rgb_png
    info = episode_summary(V1_LOG)
    assert info["summary"]["transitions"] == "2" and [s["step"] for s in info["steps"]] == [0, 1]
    report = inspect_run(V1_RUN)
    assert report["episodes"] == 1 and report["transitions"] == 2 and report["policies"]["rand"]["transitions"] == 2

    r = build([V1_RUN], tmp_path / "ds", ["test"])
    assert r["added"] == 1 and r["transitions"] == 2 and validate(tmp_path / "ds") == []

    part = tmp_path / "episode-000000.mcap.part"  # a crashed version-1 file: its complete steps are salvaged
    with open(V1_LOG, "rb") as f:
        chunks = sorted(ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes)
    part.write_bytes(V1_LOG.read_bytes()[: chunks[-1] + 100])
    salvaged = read_episode(part)
    assert not salvaged.complete and len(salvaged.steps) == 1 and salvaged.steps[0].observation.rgb_png == o.rgb_png


def test_rerun_decodes_images_depth_pinhole_and_transforms(logged):
    """Rerun's MCAP importer (rerun-sdk) turns the Foxglove channels into its own archetypes."""
    pytest.importorskip("rerun", reason="rerun-sdk is not installed")
    from rerun.chunk import McapReader

    path, _, seen = logged
    columns: dict[str, dict[str, list]] = {}
    for chunk in McapReader(path, timeline_type="duration").stream().to_chunks():
        batch = chunk.to_record_batch()
        for fld, col in zip(batch.schema, batch.columns):
            name = (fld.metadata or {}).get(b"rerun:component", fld.name.encode()).decode()
            if ":" in name and not name.startswith("Mcap"):
                columns.setdefault(chunk.entity_path, {}).setdefault(name, []).extend(col.to_pylist())
    h, w = seen[0].rgb.shape[:2]
    rgb = columns["/camera/rgb"]
    assert rgb["EncodedImage:media_type"][0] == ["image/png"] and len(rgb["EncodedImage:blob"]) == 5
    first_png = bytes(rgb["EncodedImage:blob"][0][0])
    np.testing.assert_array_equal(decode_png(first_png), seen[0].rgb)
    depth = columns["/camera/depth"]
    fmt = depth["Image:format"][0][0]
    import rerun as rr

    assert (fmt["width"], fmt["height"], fmt["channel_datatype"]) == (w, h, rr.ChannelDatatype.U16.value)
    assert len(depth["Image:buffer"][0][0]) == 2 * w * h
    pinhole = columns["/camera/calibration"]
    k = np.array(pinhole["Pinhole:image_from_camera"][0][0]).reshape(3, 3).T  # Rerun stores it column-major
    np.testing.assert_allclose(k, seen[0].camera.intrinsics, rtol=1e-6)
    assert pinhole["Pinhole:resolution"][0][0] == [w, h] and pinhole["Pinhole:parent_frame"][0] == ["overhead"]
    tf = columns["/tf"]
    assert {c[0] for c in tf["Transform3D:child_frame"]} == {"tool", "overhead"} and {
        p[0] for p in tf["Transform3D:parent_frame"]
    } == {"world"}
    cam = [t[0] for t, c in zip(tf["Transform3D:translation"], tf["Transform3D:child_frame"]) if c == ["overhead"]]
    np.testing.assert_allclose(cam[0], seen[0].camera.world_from_camera[:3, 3], rtol=1e-6)
    assert rgb["CoordinateFrame:frame"][0] == depth["CoordinateFrame:frame"][0] == pinhole["Pinhole:child_frame"][0]


def _png_scanline_filters(png: bytes) -> set[int]:
    """The filter type byte of every scanline of an 8-bit RGB, non-interlaced PNG."""
    import struct
    import zlib

    pos, idat, width, height = 8, b"", 0, 0
    while pos < len(png):
        (n,) = struct.unpack(">I", png[pos : pos + 4])
        kind, body = png[pos + 4 : pos + 8], png[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert (depth, colour, interlace) == (8, 2, 0)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = 1 + 3 * width
    assert len(raw) == stride * height
    return {raw[row * stride] for row in range(height)}


def test_observations_are_logged_as_unfiltered_pngs_that_decode_to_the_same_pixels(logged):
    """Unfiltered scanlines: a loader decodes them about twice as fast as libpng's adaptive choice."""
    path, _, seen = logged
    for k, obs in enumerate(seen):
        png = read_rgb_png(path, k)
        assert _png_scanline_filters(png) == {0}
        np.testing.assert_array_equal(decode_png(png), obs.rgb)


def test_the_png_bench_times_every_setting_on_the_logged_observations(logged, capsys):
    from collect.bench.png import CANDIDATES, main

    path, _, seen = logged
    assert main([str(path), "--images", "3", "--rounds", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"3 RGB observations at {seen[0].rgb.shape[1]}x{seen[0].rgb.shape[0]}")
    assert all(name in out for name in CANDIDATES)
    assert main([str(path.parent / "missing")]) == 2
    with pytest.raises(SystemExit) as refused:
        main([str(path), "--images", "0"])
    assert refused.value.code == 2 and "--images=0: expected at least 1" in capsys.readouterr().err
