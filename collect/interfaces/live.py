"""Live view of a running collection in the Foxglove app: `python -m collect <policy> --n N --live [PORT]`.

Design. The workers run in spawned processes, so one Foxglove WebSocket server (foxglove-sdk) runs
in the main process, on ws://127.0.0.1:PORT (8765 by default; 0 picks a free port), and the workers
send it what they see:

- `serve(port, workers)` (main process) starts the server, advertises every worker's channels at
  once, and opens a loopback `multiprocessing.connection.Listener` with a random key. Its address
  goes into the environment (`FOLDCELL_LIVE`), which the spawned workers inherit.
- `publisher()` (a worker) connects to that listener once; `collect_episode` hands it o_0 after the
  crumple and every transition. The worker encodes the image as JPEG and queues it; a background
  thread sends it, and drops messages when the main process cannot keep up, so a worker never waits
  for the viewer. Without `--live` (no `FOLDCELL_LIVE`) `publisher()` is None and nothing runs.
- A thread in the main process receives each worker's messages and logs them to that worker's
  channels. Worker i is the i-th worker process to connect.

Channels, for each worker i (`/worker<i>/...`):

| topic | schema | what |
|---|---|---|
| `/worker<i>/camera/rgb` | foxglove.CompressedImage (JPEG) | the worker's current observation |
| `/worker<i>/camera/annotations` | foxglove.ImageAnnotations | \
the action that led to it: pick (circle), place (circle), the drag between them |
| `/worker<i>/action` | JSON | the action: episode, step, primitive, pick/place pixels, policy |
| `/worker<i>/coverage` | JSON | episode, observation index, coverage (fraction of the flat shirt) and garment pixels |

Message times are the wall clock (a live view's timeline; each episode's sim time restarts at 0).
Nothing here touches the episode logs, which are the same bytes with and without `--live`.
"""

from __future__ import annotations

import atexit
import os
import queue
import sys
import threading
import time
from multiprocessing.connection import Client, Listener

import cv2
import numpy as np

ENV = "FOLDCELL_LIVE"
DEFAULT_PORT = 8765
HOST = "127.0.0.1"
JPEG_QUALITY = 80

ACTION_SCHEMA = {
    "title": "foldcell.LiveAction",
    "type": "object",
    "properties": {
        "episode": {"type": "integer"},
        "step": {"type": "integer"},
        "primitive": {"type": "string"},
        "pick_px": {"type": ["array", "null"]},
        "place_px": {"type": ["array", "null"]},
        "policy": {"type": "string"},
        "grasped": {"type": "integer"},
    },
}
COVERAGE_SCHEMA = {
    "title": "foldcell.LiveCoverage",
    "type": "object",
    "properties": {
        "episode": {"type": "integer"},
        "observation": {"type": "integer"},
        "coverage": {"type": "number"},
        "coverage_px": {"type": "integer"},
    },
}


def topics(worker: int) -> dict[str, str]:
    """The topics of worker `worker` and their schema names."""
    p = f"/worker{worker}"
    return {
        f"{p}/camera/rgb": "foxglove.CompressedImage",
        f"{p}/camera/annotations": "foxglove.ImageAnnotations",
        f"{p}/action": ACTION_SCHEMA["title"],
        f"{p}/coverage": COVERAGE_SCHEMA["title"],
    }


# ---- main process: the server ---------------------------------------------------------------


class LiveServer:
    """The Foxglove WebSocket server on 127.0.0.1 and the listener the workers send to."""

    def __init__(self, port: int = DEFAULT_PORT, workers: int = 1):
        import foxglove  # at call time: keeps foxglove out of start-up

        if not 0 <= port <= 65535:
            raise ValueError(f"--live {port}: expected a TCP port in 0..65535 (0: any free port)")
        self._foxglove = foxglove
        self.context = foxglove.Context()
        self._slots: dict[int, dict] = {}  # worker -> its channels
        self._pids: dict[int, int] = {}  # worker process id -> worker
        self._lock = threading.Lock()
        for i in range(workers):
            self._channels(i)
        try:
            self.server = foxglove.start_server(name="foldcell collect", host=HOST, port=port, context=self.context)
        except RuntimeError as err:  # FoxgloveError: "Failed to bind port: Address already in use"
            raise OSError(f"--live {port}: cannot serve on {HOST}:{port} ({err})") from None
        self.port = self.server.port
        self.url = f"ws://{HOST}:{self.port}"
        self._key = os.urandom(16)
        self._listener = Listener((HOST, 0), authkey=self._key)
        self.address = "{}:{}:{}".format(*self._listener.address, self._key.hex())
        self._closed = False
        threading.Thread(target=self._accept, name="foldcell-live-accept", daemon=True).start()

    def _channels(self, worker: int) -> dict:
        from foxglove import Channel  # at call time: keeps foxglove out of start-up
        from foxglove.channels import (  # at call time: keeps foxglove out of start-up
            CompressedImageChannel,
            ImageAnnotationsChannel,
        )

        with self._lock:
            if worker not in self._slots:
                t = list(topics(worker))
                self._slots[worker] = {
                    "rgb": CompressedImageChannel(t[0], context=self.context),
                    "annotations": ImageAnnotationsChannel(t[1], context=self.context),
                    "action": Channel(t[2], schema=ACTION_SCHEMA, context=self.context),
                    "coverage": Channel(t[3], schema=COVERAGE_SCHEMA, context=self.context),
                }
            return self._slots[worker]

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn = self._listener.accept()
            except (OSError, EOFError):  # closed, or a client without the key
                if self._closed:
                    return
                continue
            threading.Thread(target=self._receive, args=(conn,), name="foldcell-live-worker", daemon=True).start()

    def _receive(self, conn) -> None:
        with conn:
            try:
                hello = conn.recv()
                with self._lock:
                    worker = self._pids.setdefault(hello["pid"], len(self._pids))
                channels = self._channels(worker)
                while True:
                    self._log(channels, conn.recv())
            except (EOFError, OSError, KeyError, TypeError):
                return  # the worker ended (or sent something that is not ours)

    def _log(self, ch: dict, m: dict) -> None:
        from foxglove.messages import CompressedImage, Timestamp  # at call time: keeps foxglove out of start-up

        stamp = (
            Timestamp.from_epoch_nanos(m["time_ns"])
            if hasattr(Timestamp, "from_epoch_nanos")
            else Timestamp(sec=m["time_ns"] // 10**9, nsec=m["time_ns"] % 10**9)
        )
        ch["rgb"].log(
            CompressedImage(timestamp=stamp, frame_id="overhead", format="jpeg", data=m["jpeg"]), log_time=m["time_ns"]
        )
        ch["coverage"].log(
            {
                "episode": m["episode"],
                "observation": m["observation"],
                "coverage": m["coverage"],
                "coverage_px": m["coverage_px"],
            },
            log_time=m["time_ns"],
        )
        action = m.get("action")
        if action is not None:
            ch["action"].log({"episode": m["episode"], **action}, log_time=m["time_ns"])
        ch["annotations"].log(_annotations(stamp, action), log_time=m["time_ns"])

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._listener.close()
        self.server.stop()


def _annotations(stamp, action: dict | None):
    """The action that led to the image: pick (green), place (red) and the drag; none after a crumple."""
    from foxglove.messages import (  # at call time: keeps foxglove out of start-up
        CircleAnnotation,
        Color,
        ImageAnnotations,
        Point2,
        PointsAnnotation,
        PointsAnnotationType,
    )

    if action is None or action.get("pick_px") is None:
        return ImageAnnotations()
    pick, place = action["pick_px"], action.get("place_px")
    green, red = Color(r=0.1, g=0.9, b=0.2, a=1.0), Color(r=1.0, g=0.2, b=0.1, a=1.0)
    circles = [
        CircleAnnotation(
            timestamp=stamp, position=Point2(x=pick[0], y=pick[1]), diameter=14.0, thickness=3.0, outline_color=green
        )
    ]
    points = []
    if place is not None:
        circles.append(
            CircleAnnotation(
                timestamp=stamp,
                position=Point2(x=place[0], y=place[1]),
                diameter=14.0,
                thickness=3.0,
                outline_color=red,
            )
        )
        points.append(
            PointsAnnotation(
                timestamp=stamp,
                type=PointsAnnotationType.LineStrip,
                points=[Point2(x=pick[0], y=pick[1]), Point2(x=place[0], y=place[1])],
                outline_color=Color(r=1.0, g=1.0, b=1.0, a=0.8),
                thickness=2.0,
            )
        )
    return ImageAnnotations(circles=circles, points=points)


_server: LiveServer | None = None


def serve(port: int, workers: int) -> LiveServer:
    """Start the live view for this process's collection (the workers it spawns find it through
    the environment); it runs until the process ends. A port that cannot be served is a one-line error."""
    global _server
    try:
        _server = LiveServer(port, workers)
    except (OSError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None
    os.environ[ENV] = _server.address
    atexit.register(_server.close)
    print(f"live view: {_server.url} (Foxglove app: Open connection > Foxglove WebSocket > {_server.url})", flush=True)
    return _server


# ---- worker side: the publisher -------------------------------------------------------------


class Publisher:
    """Sends a worker's observations and actions to the main process's server, never blocking the worker."""

    def __init__(self, address: str):
        host, port, key = address.rsplit(":", 2)
        self._conn = Client((host, int(port)), authkey=bytes.fromhex(key))
        self._conn.send({"pid": os.getpid()})
        self._queue: queue.Queue = queue.Queue(maxsize=4)
        self.dropped = 0
        threading.Thread(target=self._send, name="foldcell-live-send", daemon=True).start()

    def _send(self) -> None:
        while True:
            m = self._queue.get()
            try:
                self._conn.send(m)
            except (OSError, EOFError, ValueError):
                return  # the main process is gone: the worker finds out through its own checks

    def _put(self, episode: int, k: int, obs, action: dict | None) -> None:
        ok, jpeg = cv2.imencode(
            ".jpg", np.ascontiguousarray(obs.rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
        )
        if not ok:
            return
        m = {
            "time_ns": time.time_ns(),
            "episode": episode,
            "observation": k,
            "jpeg": jpeg.tobytes(),
            "coverage": float(obs.coverage),
            "coverage_px": int(obs.coverage_px),
            "action": action,
        }
        try:
            self._queue.put_nowait(m)
        except queue.Full:
            self.dropped += 1  # the viewer is behind: skip this one rather than slow the collection

    def start(self, episode: int, obs) -> None:
        """Observation o_0 of episode `episode` (after the crumple)."""
        self._put(episode, 0, obs, None)

    def step(self, episode: int, tr, action: dict) -> None:
        """Transition tr: its action a_t (the dict the log writes on /action) and the o_t+1 it led to."""
        keep = {
            "step": tr.index,
            **{k: action.get(k) for k in ("primitive", "pick_px", "place_px", "policy", "grasped")},
        }
        self._put(episode, tr.index + 1, tr.next_observation, keep)


_publisher: tuple[str, Publisher | None] | None = None


def publisher() -> Publisher | None:
    """This process's publisher when its collection runs with `--live`, else None (connects once)."""
    global _publisher
    address = os.environ.get(ENV)
    if not address:
        return None
    if _publisher is None or _publisher[0] != address:
        try:
            _publisher = (address, Publisher(address))
        except (OSError, EOFError, ValueError) as err:
            print(
                f"live view: worker {os.getpid()} cannot reach the main process ({err}); collecting without it",
                file=sys.stderr,
            )
            _publisher = (address, None)
    return _publisher[1]
