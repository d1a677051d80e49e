"""The live view (`--live`): a real Foxglove WebSocket server on loopback, a real WebSocket client,
real episodes from the sim."""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from websockets.sync.client import connect

from collect.cell.config import PrimitiveConfig
from collect.interfaces import live
from collect.policies.baselines import RandomPolicy
from collect.recording.collector import collect_episode
from collect.recording.log import read_episode

ROOT = Path(__file__).resolve().parents[2]
SPEC = {
    "seed": 4,
    "primitives": {**PrimitiveConfig(crumple_drops=1).__dict__},
    "policy": {"_target_": "collect.policies.baselines.RandomPolicy.for_cell"},
    "cell": {},
    "stop_at_flat": False,
    "split": "train",
}
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
WAIT_S = 120  # an upper bound on each wait for the server, never a timing assertion


def advertised(ws) -> dict[str, dict]:
    """Read the server's opening messages up to its channel advertisement: topic -> channel."""
    channels: dict[str, dict] = {}
    while not channels:
        msg = json.loads(ws.recv(timeout=WAIT_S))
        if msg["op"] == "advertise":
            channels = {c["topic"]: c for c in msg["channels"]}
    return channels


def subscribe(ws, channels: dict[str, dict], topics) -> dict[int, str]:
    subs = {i + 1: t for i, t in enumerate(topics)}
    ws.send(
        json.dumps(
            {"op": "subscribe", "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}
        )
    )
    return subs


def receive(ws, subs: dict[int, str], until) -> dict[str, list[bytes]]:
    """Message payloads by topic (binary opcode 1: subscription id u32, log time u64, payload) until `until(got)`."""
    got: dict[str, list[bytes]] = {t: [] for t in subs.values()}
    while not until(got):
        frame = ws.recv(timeout=WAIT_S)
        if isinstance(frame, bytes) and frame[0] == 1:
            sub, _ = struct.unpack_from("<IQ", frame, 1)
            got[subs[sub]].append(frame[13:])
    return got


@pytest.fixture
def server(monkeypatch):
    s = live.LiveServer(port=0, workers=2)
    monkeypatch.setenv(live.ENV, s.address)  # what serve() does for the workers it spawns
    yield s
    s.close()


def test_a_client_sees_every_workers_channels_and_an_episode_as_it_runs(server, cell, tmp_path):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    with connect(server.url, subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S, max_size=None) as ws:
        channels = advertised(ws)
        expected = {**live.topics(0), **live.topics(1)}
        assert set(channels) == set(expected)
        assert {t: c["schemaName"] for t, c in channels.items()} == expected
        assert (
            channels["/worker0/camera/rgb"]["encoding"] == "protobuf"
            and channels["/worker0/coverage"]["encoding"] == "json"
        )
        subs = subscribe(ws, channels, [t for t in channels if t.startswith("/worker0/")])

        path = tmp_path / "live" / "episode-000000.mcap"
        path.parent.mkdir()
        collect_episode(cell, RandomPolicy.for_cell(cell), SPEC, 0, 2, path)  # this process is "worker 0"
        got = receive(ws, subs, lambda g: len(g["/worker0/coverage"]) >= 3 and len(g["/worker0/action"]) >= 2)

    ep = read_episode(path)
    coverage = [json.loads(m) for m in got["/worker0/coverage"]]
    assert [c["observation"] for c in coverage] == [0, 1, 2] and {c["episode"] for c in coverage} == {0}
    assert [c["coverage_px"] for c in coverage] == [ep.steps[0].record["coverage_before_px"]] + [
        s.record["coverage_after_px"] for s in ep.steps
    ]
    actions = [json.loads(m) for m in got["/worker0/action"]]
    assert [a["step"] for a in actions] == [0, 1] and [a["pick_px"] for a in actions] == [
        s.action["pick_px"] for s in ep.steps
    ]
    image = CompressedImage.FromString(got["/worker0/camera/rgb"][-1])
    assert image.format == "jpeg"
    assert (
        cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR).shape
        == ep.steps[-1].next_observation.rgb.shape
    )

    # The episode log is the same bytes as without --live.
    os.environ.pop(live.ENV)
    plain = tmp_path / "plain" / "episode-000000.mcap"
    plain.parent.mkdir()
    collect_episode(cell, RandomPolicy.for_cell(cell), SPEC, 0, 2, plain)
    assert plain.read_bytes() == path.read_bytes()


def test_without_live_there_is_no_publisher(monkeypatch):
    monkeypatch.delenv(live.ENV, raising=False)
    assert live.publisher() is None


def test_collect_live_serves_the_spawned_workers(tmp_path):
    """`python -m collect ... --live=0`: the server in the main process, the workers' frames through it."""
    err = open(tmp_path / "stderr.txt", "w")
    # The fast cell: with the calibrated pinch a one-drop crumple can slip and leave the shirt at C,
    # ending an episode before its first action.
    cmd = [sys.executable, "-m", "collect", "rand", "--n", "4", "--reset-every", "2", "--workers", "2",
           "primitives.crumple_drops=1", "cell=sim_fast", "cell.camera.width=160", "cell.camera.height=90",
           "--out", str(tmp_path / "run"), "--live=0"]  # fmt: skip
    main = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True, env={**os.environ, "MUJOCO_GL": "egl"}
    )
    try:
        line = ""
        while not line.startswith("live view: "):
            line = main.stdout.readline()
            assert line, (tmp_path / "stderr.txt").read_text()[-3000:]
        url = line.split()[2]
        assert url.startswith("ws://127.0.0.1:")
        with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S, max_size=None) as ws:
            channels = advertised(ws)
            assert {**live.topics(0), **live.topics(1)}.keys() == channels.keys()
            subs = subscribe(ws, channels, ["/worker0/coverage", "/worker1/coverage"])
            got = receive(ws, subs, lambda g: sum(map(len, g.values())) >= 2)
        seen = [json.loads(m) for ms in got.values() for m in ms]
        assert all(0.0 < c["coverage"] < 1.5 and c["episode"] in (0, 1) for c in seen)
        out, _ = main.communicate(timeout=600)
    finally:
        if main.poll() is None:
            main.kill()
        err.close()
    assert main.returncode == 0, (tmp_path / "stderr.txt").read_text()[-3000:]
    assert "4 transitions in 2 episodes" in out


def test_a_port_that_cannot_be_served_is_refused_by_name(server, tmp_path):
    taken = server.port
    r = subprocess.run(
        [sys.executable, "-m", "collect", "rand", "--n", "1", "--out", str(tmp_path / "run"), f"--live={taken}"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 1 and f"error: --live {taken}: cannot serve on 127.0.0.1:{taken}" in r.stderr
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="--live 70000: expected a TCP port"):
        live.LiveServer(port=70000)
