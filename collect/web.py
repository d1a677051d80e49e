"""The people in the loop: one FastAPI app and one static page (`web_static/index.html`, a canvas, no
build step) for teleoperation and for labelling.

- `TeleopSession` backs `python -m collect human` (the `human` policy, collect/human.py): the cell's
  current overhead image, coverage and action count; the person's pick and place (two clicks or a
  drag, confirmed with a key) become the policy's action, which runs inside the normal collector
  and is logged like any policy's. End episode / reset (crumpled or flat) between actions.
- `LabelSession` backs `python -m datasets label DIR --labeler human` and `datasets dagger
  --labeler human` (`serve_labelling`): the dataset's observations without a human label of the
  kind, in dataset order; each observation's labels go through `datasets.labels.add_labels`
  (source `human`, the annotator as labeller, the round) when the person moves on, so stopping the
  server or closing the browser loses at most the observation on screen; a re-run resumes at the
  first unlabelled observation.

Security: the server listens on 127.0.0.1 unless told otherwise, and then answers only requests
whose Host is a loopback name (no DNS rebinding). Any other address needs the token printed once
in the URL: every request must carry it (header `X-Foldcell-Token`, or `?token=`), else 401.
The client names observations by their place in the served queue only (never a path); request
bodies are JSON objects checked key by key (pixels inside the image, known kinds and names), and a
bad one gets a 4xx whose one line names the problem, with nothing written.
"""

import errno
import getpass
import ipaddress
import json
import math
import os
import re
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from collect.files import write_atomic

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
TOKEN_HEADER = "X-Foldcell-Token"
MAX_BODY = 64 * 1024  # bytes: a label body is a few hundred
MAX_LABELS = 64  # points one observation may get
STATIC = Path(__file__).with_name("web_static")
LABEL_KINDS = ("pick", "keypoint", "fold")


class WebError(ValueError):
    """A refused request (its HTTP status and one line naming the problem), or a server that cannot start."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ---- request checks --------------------------------------------------------------------------


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WebError(f"{name}={json.dumps(value)}: expected a finite number", 422)
    return float(value)


def _integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise WebError(f"{name}={json.dumps(value)}: expected an integer", 422)
    return value


def _keys(obj: Any, name: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    if not isinstance(obj, dict):
        raise WebError(f"{name}: expected a JSON object, got {json.dumps(obj)[:60]}", 422)
    unknown = sorted(set(obj) - set(required) - set(optional))
    if unknown:
        raise WebError(f"{name}: unknown key(s) {unknown}; expected {', '.join(required + optional)}", 422)
    missing = [k for k in required if k not in obj]
    if missing:
        raise WebError(f"{name}: missing {', '.join(missing)}", 422)
    return obj


def _pixel(value: Any, name: str, width: int, height: int) -> tuple[float, float]:
    """A pick or place of the cell: [u, v] with 0 <= u <= width - 1, 0 <= v <= height - 1 (Camera.check_pixel)."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise WebError(f"{name}={json.dumps(value)}: expected [u, v]", 422)
    u, v = _number(value[0], f"{name}[0]"), _number(value[1], f"{name}[1]")
    if not (0 <= u <= width - 1 and 0 <= v <= height - 1):
        raise WebError(f"{name}=({u:g}, {v:g}): outside the {width}x{height} image; expected u in [0, {width - 1}], v in [0, {height - 1}]", 422)
    return u, v


def _label_point(obj: dict, a: str, b: str, where: str, width: int, height: int) -> tuple[float, float]:
    """A label point, by the dataset's rule (`datasets.schema.point_in_image`: pixel k covers [k - 0.5, k + 0.5))."""
    from datasets import schema as S

    u, v = _number(obj[a], f"{where}.{a}"), _number(obj[b], f"{where}.{b}")
    if not S.point_in_image(u, v, width, height):
        raise WebError(f"{where}: point {a},{b}=({u:g}, {v:g}) outside the {width}x{height} image; expected {S.image_range(width, height)}", 422)
    return u, v


async def _json_body(request) -> dict:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "application/json":
        raise WebError(f"content-type {ctype or '(none)'!r}: expected application/json", 415)
    size = request.headers.get("content-length")
    if size is not None and size.isdigit() and int(size) > MAX_BODY:
        raise WebError(f"body of {size} bytes: larger than {MAX_BODY}", 413)
    raw = await request.body()
    if len(raw) > MAX_BODY:
        raise WebError(f"body of {len(raw)} bytes: larger than {MAX_BODY}", 413)

    def no_constant(name):
        raise ValueError(f"{name} is not a number JSON allows")

    try:
        data = json.loads(raw, parse_constant=no_constant)
    except ValueError as err:
        raise WebError(f"body: not JSON ({getattr(err, 'msg', err)})", 400) from None
    if not isinstance(data, dict):
        raise WebError(f"body: expected a JSON object, got {raw[:60].decode('utf-8', 'replace')}", 422)
    return data


def _item(text: str, n: int, what: str = "observation") -> int:
    """A queue position from a path segment: only 0 .. n - 1 name anything."""
    if not re.fullmatch(r"\d{1,9}", text) or int(text) >= n:
        raise WebError(f"{what} {text[:40]!r}: not one this server serves (0 .. {n - 1})" if n else f"{what} {text[:40]!r}: this server serves none", 404)
    return int(text)


# ---- the app ---------------------------------------------------------------------------------


def make_app(session, token: str | None, loopback: bool):
    """The FastAPI app serving `session` (a TeleopSession or a LabelSession) and the page."""
    from fastapi import FastAPI, Request
    from fastapi.responses import HTMLResponse, JSONResponse, Response
    from starlette.concurrency import run_in_threadpool

    page = (STATIC / "index.html").read_bytes()
    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    headers = {
        "Cache-Control": "no-store",
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",  # the token is in the page's URL
        "X-Frame-Options": "DENY",
        "Content-Security-Policy": "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src blob: data:; connect-src 'self'",
    }

    def error(status: int, message: str):
        return JSONResponse({"detail": message}, status_code=status, headers=headers)

    @app.middleware("http")
    async def guard(request: Request, call_next):
        if loopback:
            host = request.headers.get("host", "")
            name = host[1:].split("]")[0] if host.startswith("[") else host.rsplit(":", 1)[0]
            if not is_loopback(name):
                return error(400, f"Host {host[:80]!r}: this server answers requests to a loopback address only (127.0.0.1, localhost)")
        if token is not None:
            given = request.headers.get(TOKEN_HEADER) or request.query_params.get("token") or ""
            if not secrets.compare_digest(given.encode(), token.encode()):
                what = "wrong token" if given else f"no token (header {TOKEN_HEADER} or ?token=)"
                return error(401, f"{what}: open the URL the server printed, which carries it")
        response = await call_next(request)
        response.headers.update(headers)
        return response

    @app.exception_handler(WebError)
    async def refused(request, err: WebError):
        return error(err.status, str(err))

    @app.exception_handler(404)
    async def not_found(request, err):
        return error(404, f"{request.url.path[:80]}: no such page or API")

    @app.exception_handler(405)
    async def bad_method(request, err):
        return error(405, f"{request.method} {request.url.path[:80]}: not allowed here")

    @app.get("/")
    def index():
        return HTMLResponse(page)

    @app.get("/api/session")
    def describe():
        return session.describe()

    if session.mode == "teleop":

        @app.get("/api/teleop/state")
        def teleop_state():
            return session.state()

        @app.get("/api/teleop/image/{seq}")
        def teleop_image(seq: str):
            return Response(session.image(seq), media_type="image/png")

        @app.post("/api/teleop/action")
        async def teleop_action(request: Request):
            return session.submit_action(await _json_body(request))

        @app.post("/api/teleop/end")
        async def teleop_end(request: Request):
            return session.submit_end(await _json_body(request))

    else:

        @app.get("/api/label/state")
        def label_state():
            return session.state()

        @app.get("/api/label/image/{item}")
        def label_image(item: str):
            return Response(session.image(item), media_type="image/png")

        @app.get("/api/label/aep/{item}")
        def label_aep(item: str, u: str = "", v: str = ""):
            return session.aep(item, u, v)

        @app.post("/api/label/submit")
        async def label_submit(request: Request):
            body = await _json_body(request)
            return await run_in_threadpool(session.submit, body)

        @app.post("/api/label/skip")
        async def label_skip(request: Request):
            body = await _json_body(request)
            return await run_in_threadpool(session.skip, body)

    return app


class Server:
    """uvicorn serving an app from a background thread, on a socket bound here (so a port in use
    or a bad address fails at once, in one line, and port 0 gets a free port)."""

    def __init__(self, session, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, flags: tuple[str, str] = ("--host", "--port")):
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise WebError(f"{flags[1]}={port!r}: expected a port number in [0, 65535] (0: a free one)")
        self.session, self.host, self.port, self.flags = session, str(host), port, flags
        self.loopback = is_loopback(self.host)
        self.token = None if self.loopback else secrets.token_urlsafe(24)
        self._server = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        shown = socket.gethostname() if self.host in ("0.0.0.0", "::", "") else self.host
        if ":" in shown:
            shown = f"[{shown}]"
        return f"http://{shown}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def _bind(self) -> socket.socket:
        host_flag, port_flag = self.flags
        try:
            family, kind, proto, _, addr = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        except (socket.gaierror, UnicodeError) as err:
            raise WebError(f"{host_flag}={self.host}: not an address to listen on ({getattr(err, 'strerror', None) or err})") from None
        sock = socket.socket(family, kind, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
            sock.listen(64)
        except OSError as err:
            sock.close()
            if err.errno == errno.EADDRINUSE:
                raise WebError(f"{port_flag}={self.port}: in use on {self.host} (another server, or a second session); choose another (0: a free one)") from None
            raise WebError(f"{host_flag}={self.host} {port_flag}={self.port}: cannot listen ({err.strerror or err})") from None
        return sock

    def start(self) -> "Server":
        import uvicorn

        sock = self._bind()
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(make_app(self.session, self.token, self.loopback), log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=3)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [sock]}, name="foldcell-web", daemon=True)
        self._thread.start()
        while not self._server.started:  # a few milliseconds
            if not self._thread.is_alive():
                raise WebError(f"the web server on {self.host}:{self.port} stopped while starting")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(10)


# ---- teleoperation ---------------------------------------------------------------------------


@dataclass
class Decision:
    """What the person chose for an observation: an action (pick and place pixels) or to end the
    episode (`start`: the next episode's start state, None for the policy's default)."""

    kind: str  # "action" | "end"
    pick: tuple[float, float] | None = None
    place: tuple[float, float] | None = None
    start: str | None = None


TELEOP_STARTS = ("crumpled", "flat")


class TeleopSession:
    """The state shared between the human policy (the worker's main thread, which waits in `wait`)
    and the page (the server's threads)."""

    mode = "teleop"

    def __init__(self, primitive: str, parent_pid: int | None = None):
        self.primitive = primitive
        self._cv = threading.Condition()
        self._obs = None
        self._png = b""
        self.seq = 0  # the observation on screen; each new one gets the next number
        self.width = self.height = 0
        self.waiting: str | None = None  # None (the cell is busy), "done" (an action or the end), "act" (an action only)
        self._decision: Decision | None = None
        self.episode = 0
        self.actions = 0  # in this episode
        self.total = 0  # this session
        self.coverage: float | None = None
        self.flat = False
        self.last: dict | None = None  # the episode's previous action, drawn faded
        self.message = "starting: the cell brings the garment to its start state"  # what the cell does now
        self.notice: str | None = None  # what happened that the person should know, until their next decision
        self.parent_pid = os.getppid() if parent_pid is None else parent_pid

    def describe(self) -> dict:
        return {"mode": "teleop", "primitive": self.primitive, "starts": list(TELEOP_STARTS)}

    def state(self) -> dict:
        with self._cv:
            return {
                "seq": self.seq, "width": self.width, "height": self.height, "waiting": self.waiting, "can_end": self.waiting == "done",
                "episode": self.episode, "actions": self.actions, "total": self.total, "coverage": self.coverage, "flat": self.flat,
                "primitive": self.primitive, "last": self.last, "message": self.message, "notice": self.notice,
            }

    def image(self, seq: str) -> bytes:
        with self._cv:
            if not self._png or seq != str(self.seq):
                raise WebError(f"observation {seq[:40]!r}: not the one on the cell now ({self.seq})", 404)
            return self._png

    # the policy's side

    def new_episode(self, note: str | None = None) -> None:
        with self._cv:
            self.episode += 1
            self.actions, self.last, self.waiting = 0, None, None
            self.message = f"episode {self.episode}: started"
            if note:
                self.notice = note
            self._cv.notify_all()

    def note(self, notice: str) -> None:
        with self._cv:
            self.notice = notice
            self._cv.notify_all()

    def acted(self, decision: Decision) -> None:
        with self._cv:
            self.actions += 1
            self.total += 1
            self.last = {"pick": list(decision.pick), "place": list(decision.place)}
            self.message = f"running action {self.actions} on the cell"

    def wait(self, obs, can_end: bool) -> Decision:
        """Show `obs` and wait for the person's decision (an end only where `can_end`)."""
        import cv2

        from collect.collector import CollectError

        with self._cv:
            if obs is not self._obs:
                ok, png = cv2.imencode(".png", np.ascontiguousarray(obs.rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
                if not ok:
                    raise CollectError("human: PNG encoding of the observation failed")
                self._obs, self._png = obs, png.tobytes()
                self.seq += 1
                self.height, self.width = obs.rgb.shape[:2]
                self.coverage, self.flat = float(obs.coverage), bool(obs.flat)
            self.waiting = "done" if can_end else "act"
            self._decision = None
            self.message = f"episode {self.episode}, action {self.actions + 1}: your move"
            self._cv.notify_all()
            while self._decision is None:
                self._cv.wait(1.0)
                if os.getppid() != self.parent_pid:
                    raise CollectError("human: the run's main process is gone; stopping")
            decision, self._decision, self.waiting = self._decision, None, None
            return decision

    # the page's side

    def _check_seq(self, body: dict) -> None:
        seq = _integer(body["seq"], "seq")
        if self.waiting is None:
            raise WebError("no observation waits for a decision now (an action is running or an episode is starting); wait for the next image", 409)
        if seq != self.seq:
            raise WebError(f"seq={seq}: not the observation on the cell now ({self.seq}); the page shows an old image", 409)

    def submit_action(self, body: dict) -> dict:
        _keys(body, "body", ("seq", "pick", "place"))
        with self._cv:
            self._check_seq(body)
            pick = _pixel(body["pick"], "pick", self.width, self.height)
            place = _pixel(body["place"], "place", self.width, self.height)
            self._decision = Decision("action", pick, place)
            self.waiting, self.notice = None, None
            self.message = f"running action {self.actions + 1} on the cell"
            self._cv.notify_all()
            return {"ok": True, "seq": self.seq}

    def submit_end(self, body: dict) -> dict:
        _keys(body, "body", ("seq",), ("start",))
        start = body.get("start")
        if start is not None and start not in TELEOP_STARTS:
            raise WebError(f"start={json.dumps(start)}: expected one of {list(TELEOP_STARTS)} or null (the policy's own start)", 422)
        with self._cv:
            self._check_seq(body)
            if self.waiting != "done":
                raise WebError("this episode cannot end on request: the run does not ask the policy whether it is done "
                               "(--no-stop-at-flat, or an evaluation's stop rule); it ends after its actions", 409)
            self._decision = Decision("end", start=start)
            self.waiting = None
            self.message = "starting the next episode"
            self.notice = f"you ended episode {self.episode}" + (f"; the next starts {start}" if start else "")
            self._cv.notify_all()
            return {"ok": True, "seq": self.seq}


# ---- labelling -------------------------------------------------------------------------------


def check_annotator(name: str | None) -> str:
    """The annotator's name (the login name by default): 1-64 printable characters."""
    if name is None:
        try:
            name = getpass.getuser()
        except (KeyError, OSError):
            name = "human"
    if not isinstance(name, str) or not 1 <= len(name) <= 64 or not name.isprintable() or name.strip() != name:
        raise WebError(f"--name={name!r}: expected 1 to 64 printable characters, no leading or trailing space")
    return name


class LabelSession:
    """A dataset's observations without a human label of `kind` (`datasets.labels.label_queue`),
    served one at a time in dataset order; each moves on by `submit` (its labels written through
    `add_labels` first) or `skip`. `journal` (a DAgger round's run directory) keeps a copy of each
    observation's rows outside the dataset, replayed into it at the next start."""

    mode = "label"

    def __init__(self, out: Path, kind: str, name: str, round_: int = 0, episode_ids=None, journal: Path | None = None):
        from datasets import schema as S
        from datasets.labels import label_queue

        if kind not in LABEL_KINDS:
            raise WebError(f"--kind={kind!r}: expected one of {list(LABEL_KINDS)}")
        if isinstance(round_, bool) or not isinstance(round_, int) or round_ < 0:
            raise WebError(f"--round={round_!r}: expected a non-negative integer")
        self.out, self.kind, self.name, self.round = Path(out), kind, check_annotator(name), round_
        self.file_name = f"human-{re.sub(r'[^A-Za-z0-9_.-]', '_', self.name)}-r{round_}"
        cols = ["episode_id", "width", "height", "perception", "cell"]
        self._episodes = {e["episode_id"]: e for e in S.read_table(self.out / S.EPISODES_FILE, columns=cols).to_pylist()}
        self.journal = Path(journal) if journal is not None else None
        self._lock = threading.RLock()
        self.replayed = self._replay(episode_ids) if self.journal is not None else 0
        self.queue: list[tuple[str, int]] = label_queue(self.out, kind, "human", episode_ids)
        self.position = 0
        self.labelled = self.skipped = self.rows = 0
        self.finished = threading.Event()
        if not self.queue:
            self.finished.set()
        self._rows_cache: tuple[str | None, dict] = (None, {})
        self._mask_cache: tuple[int | None, Any] = (None, None)
        self._perceptions: dict[str, Any] = {}

    # what the page asks

    def describe(self) -> dict:
        from collect.garment import KEYPOINT_NAMES

        return {"mode": "label", "kind": self.kind, "annotator": self.name, "round": self.round, "keypoints": list(KEYPOINT_NAMES), "total": len(self.queue)}

    def state(self) -> dict:
        with self._lock:
            return self._state()

    def _state(self) -> dict:
        current = None
        if self.position < len(self.queue):
            eid, k = self.queue[self.position]
            e = self._episodes[eid]
            current = {"item": self.position, "episode_id": eid, "obs_index": k, "width": e["width"], "height": e["height"]}
        return {"kind": self.kind, "annotator": self.name, "round": self.round, "total": len(self.queue), "position": self.position,
                "labelled": self.labelled, "skipped": self.skipped, "labels": self.rows, "current": current}

    def image(self, item: str) -> bytes:
        """The log's own PNG bytes of queue item `item`."""
        i = _item(item, len(self.queue))
        eid, k = self.queue[i]
        with self._lock:
            return self._image(eid, k)

    def _image(self, eid: str, k: int) -> bytes:
        from datasets import schema as S

        cached, rows = self._rows_cache
        if cached != eid:
            table = S.read_table(self.out / S.TRANSITIONS_DIR / f"{eid}.parquet", columns=["step", "obs_rgb", "next_rgb"]).to_pylist()
            rows = {r["step"]: r["obs_rgb"] for r in table}
            if table:
                rows[table[-1]["step"] + 1] = table[-1]["next_rgb"]
            self._rows_cache = (eid, rows)
        return rows[k]

    def _perception(self, e: dict):
        from collect.perception import GarmentPerception

        key = e["perception"] or e["cell"]
        if key not in self._perceptions:
            if e["perception"]:
                self._perceptions[key] = GarmentPerception.from_dict(json.loads(e["perception"]))
            else:  # a dataset from before logs recorded perception: measure it on the logged cell
                from collect.config import make_cell

                cell = make_cell(json.loads(e["cell"]) if e["cell"] else {})
                try:
                    self._perceptions[key] = cell.perception
                finally:
                    cell.close()
        return self._perceptions[key]

    def aep(self, item: str, u: str, v: str) -> dict:
        """Where AEP's analytic edge pull would place a pick at (u, v) of item `item`."""
        from collect import perception as P
        from collect.log import decode_png
        from collect.policies import EdgePullParams, edge_pull_gain

        if self.kind != "pick":
            raise WebError(f"the AEP place is shown for pick labels; this session labels {self.kind}", 409)
        i = _item(item, len(self.queue))
        e = self._episodes[self.queue[i][0]]
        w, h = e["width"], e["height"]
        try:
            point = [float(u), float(v)]
        except ValueError:
            raise WebError(f"u={u[:20]!r}, v={v[:20]!r}: expected numbers", 422) from None
        pu, pv = _label_point({"u": point[0], "v": point[1]}, "u", "v", "pick", w, h)
        with self._lock:
            if self._mask_cache[0] != i:
                self._mask_cache = (i, self._perception(e).mask(decode_png(self._image(*self.queue[i]))))
            mask = self._mask_cache[1]
        if not mask.any():
            raise WebError("no garment in this image: AEP has no place for it", 409)
        params = EdgePullParams()
        k = edge_pull_gain(params, P.coverage_px(mask) / self._perception(e).flat_px)
        place = np.clip(P.edge_pull_place(mask, (pu, pv), k), [0, 0], [w - 1, h - 1])
        return {"pick": [pu, pv], "place": [float(place[0]), float(place[1])], "k": k}

    def _rows(self, labels: Any, eid: str, k: int) -> list[dict]:
        from collect.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES

        e = self._episodes[eid]
        w, h = e["width"], e["height"]
        if not isinstance(labels, list):
            raise WebError(f"labels={json.dumps(labels)[:60]}: expected a list", 422)
        if not labels:
            raise WebError("labels: empty; mark at least one point, or skip the observation", 422)
        if len(labels) > MAX_LABELS:
            raise WebError(f"labels: {len(labels)} of them; at most {MAX_LABELS} per observation", 422)
        base = {"episode_id": eid, "obs_index": k, "kind": self.kind, "source": "human", "labeler": self.name, "round": self.round}
        rows, names = [], set()
        for j, lab in enumerate(labels):
            where = f"labels[{j}]"
            if self.kind == "pick":
                _keys(lab, where, ("u", "v"))
                u, v = _label_point(lab, "u", "v", where, w, h)
                rows.append({**base, "u": u, "v": v, "visible": True})
            elif self.kind == "fold":
                _keys(lab, where, ("u", "v", "u2", "v2"))
                u, v = _label_point(lab, "u", "v", where, w, h)
                u2, v2 = _label_point(lab, "u2", "v2", where, w, h)
                rows.append({**base, "u": u, "v": v, "u2": u2, "v2": v2, "visible": True})
            else:
                _keys(lab, where, ("name", "u", "v", "visible"))
                name = lab["name"]
                if name not in KEYPOINT_CLASSES:
                    raise WebError(f"{where}.name={json.dumps(name)[:60]}: expected one of {list(KEYPOINT_NAMES)}", 422)
                if name in names:
                    raise WebError(f"{where}.name={name!r}: marked twice; each keypoint at most once", 422)
                names.add(name)
                if not isinstance(lab["visible"], bool):
                    raise WebError(f"{where}.visible={json.dumps(lab['visible'])[:20]}: expected true or false", 422)
                u, v = _label_point(lab, "u", "v", where, w, h)
                rows.append({**base, "u": u, "v": v, "keypoint_class": KEYPOINT_CLASSES[name], "keypoint_name": name, "visible": lab["visible"]})
        return rows

    def _current(self, body: dict) -> tuple[str, int]:
        item = _integer(body["item"], "item")
        if self.position >= len(self.queue):
            raise WebError(f"item={item}: the queue is done; nothing is on screen", 409)
        if item != self.position:
            raise WebError(f"item={item}: not the observation on screen ({self.position}); reload the page", 409)
        return self.queue[item]

    def submit(self, body: dict) -> dict:
        """Write the observation's labels (validated whole first: a refusal writes nothing), move on."""
        from datasets import schema as S
        from datasets.labels import add_labels

        _keys(body, "body", ("item", "labels"))
        with self._lock:
            eid, k = self._current(body)
            rows = self._rows(body["labels"], eid, k)
            if self.journal is not None:
                self._journal_write(eid, k, rows)
            try:
                path = add_labels(self.out, rows, self.file_name)
            except S.DatasetError as err:  # add_labels' own checks (they agree with ours; a bug if reached)
                raise WebError(str(err), 422) from None
            self.position += 1
            self.labelled += 1
            self.rows += len(rows)
            self._done_check()
            return {"written": len(rows), "file": path.name, "state": self._state()}

    def skip(self, body: dict) -> dict:
        _keys(body, "body", ("item",))
        with self._lock:
            self._current(body)
            self.position += 1
            self.skipped += 1
            self._done_check()
            return {"state": self._state()}

    def _done_check(self) -> None:
        if self.position >= len(self.queue):
            self.finished.set()

    # the journal (DAgger rounds: the dataset being written is a staging directory until the round ends)

    def _journal_path(self, eid: str, k: int) -> Path:
        return self.journal / f"{self.kind}-{eid}-{k:06d}.json"

    def _journal_write(self, eid: str, k: int, rows: list[dict]) -> None:
        self.journal.mkdir(parents=True, exist_ok=True)
        path = self._journal_path(eid, k)
        write_atomic(path, json.dumps({"rows": rows}))

    def _replay(self, episode_ids) -> int:
        """Add the journal's rows of observations the dataset has no human label of this kind for."""
        from datasets import schema as S
        from datasets.labels import add_labels, label_queue

        if not self.journal.is_dir():
            return 0
        todo = set(label_queue(self.out, self.kind, "human", episode_ids))
        rows = []
        for f in sorted(self.journal.glob(f"{self.kind}-*.json")):
            try:
                got = json.loads(f.read_text())["rows"]
            except (OSError, ValueError, KeyError, TypeError) as err:
                raise S.DatasetError(f"{f}: an unreadable label journal entry ({err}); move it away to go on without it") from None
            if got and (got[0].get("episode_id"), got[0].get("obs_index")) in todo:
                rows += got
        if rows:
            add_labels(self.out, rows, self.file_name)
        return len(rows)

    def summary(self) -> dict:
        with self._lock:
            return {"kind": self.kind, "annotator": self.name, "round": self.round, "observations": len(self.queue), "labelled": self.labelled,
                    "skipped": self.skipped, "remaining": len(self.queue) - self.position, "labels": self.rows + self.replayed, "replayed": self.replayed}


def serve_labelling(out: Path, kind: str = "pick", name: str | None = None, round_: int = 0, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                    episode_ids=None, journal: Path | None = None) -> dict:
    """Serve the labelling page for dataset `out` until its queue is done (each observation labelled
    or skipped); returns the session's figures. Holds the dataset for writing throughout. Ctrl-C
    ends it early (KeyboardInterrupt): what the person moved on from is written."""
    from datasets import schema as S
    from datasets.labels import writing

    try:
        name = check_annotator(name)
        with writing(Path(out)) as out:
            session = LabelSession(out, kind, name, round_, episode_ids, journal)
            if session.finished.is_set():
                print(f"label: {out}: every observation has a human {kind} label; nothing to serve", flush=True)
                return session.summary()
            server = Server(session, host, port).start()
            try:
                print(f"label: {len(session.queue)} observations of {out} to label ({kind}, as {name!r}, round {round_}); open {server.url}", flush=True)
                while not session.finished.wait(0.5):  # Ctrl-C and SIGTERM reach this thread
                    pass
            finally:
                server.stop()
            return session.summary()
    except WebError as err:
        raise S.DatasetError(str(err)) from None

