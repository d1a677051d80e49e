"""The people in the loop: one FastAPI app and one static page (`web_static/index.html`, a canvas, no
build step), for teleoperation here and for labelling (datasets.label_web).

- `TeleopSession` backs `python -m collect human` (the `human` policy, collect/policies/human.py): the cell's
  current overhead image, coverage and action count; the person's pick and place (two clicks or a
  drag, confirmed with a key) become the policy's action, which runs inside the normal collector
  and is logged like any policy's. End episode / reset (crumpled or flat) between actions.
- A session adds its own API to the app (`add_routes`); `Server` serves it from a thread.

Security: the server listens on 127.0.0.1 unless told otherwise, and then answers only requests
whose Host is a loopback name (no DNS rebinding). Any other address needs the token printed once
in the URL: every request must carry it (header `X-Foldcell-Token`, or `?token=`), else 401.
The client names observations by their place in the served queue only (never a path); request
bodies are JSON objects checked key by key (pixels inside the image, known kinds and names), and a
bad one gets a 4xx whose one line names the problem, with nothing written.
"""

import errno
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

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
TOKEN_HEADER = "X-Foldcell-Token"
MAX_BODY = 64 * 1024  # bytes: a label body is a few hundred
STATIC = Path(__file__).with_name("web_static")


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


def number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WebError(f"{name}={json.dumps(value)}: expected a finite number", 422)
    return float(value)


def integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise WebError(f"{name}={json.dumps(value)}: expected an integer", 422)
    return value


def check_keys(obj: Any, name: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    if not isinstance(obj, dict):
        raise WebError(f"{name}: expected a JSON object, got {json.dumps(obj)[:60]}", 422)
    unknown = sorted(set(obj) - set(required) - set(optional))
    if unknown:
        raise WebError(f"{name}: unknown key(s) {unknown}; expected {', '.join(required + optional)}", 422)
    missing = [k for k in required if k not in obj]
    if missing:
        raise WebError(f"{name}: missing {', '.join(missing)}", 422)
    return obj


def pixel(value: Any, name: str, width: int, height: int) -> tuple[float, float]:
    """A pick or place of the cell: [u, v] with 0 <= u <= width - 1, 0 <= v <= height - 1 (Camera.check_pixel)."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise WebError(f"{name}={json.dumps(value)}: expected [u, v]", 422)
    u, v = number(value[0], f"{name}[0]"), number(value[1], f"{name}[1]")
    if not (0 <= u <= width - 1 and 0 <= v <= height - 1):
        raise WebError(
            f"{name}=({u:g}, {v:g}): outside the {width}x{height} image; expected u in [0, {width - 1}], v in [0, "
            f"{height - 1}]",
            422,
        )
    return u, v


async def json_body(request) -> dict:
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
    except RecursionError:  # [[[[...: deeper than Python's decoder goes
        raise WebError("body: JSON nested too deeply; expected an object of a few levels", 400) from None
    if not isinstance(data, dict):
        raise WebError(f"body: expected a JSON object, got {raw[:60].decode('utf-8', 'replace')}", 422)
    return data


def queue_item(text: str, n: int, what: str = "observation") -> int:
    """A queue position from a path segment: only 0 .. n - 1 name anything."""
    if not re.fullmatch(r"\d{1,9}", text) or int(text) >= n:
        raise WebError(
            f"{what} {text[:40]!r}: not one this server serves (0 .. {n - 1})"
            if n
            else f"{what} {text[:40]!r}: this server serves none",
            404,
        )
    return int(text)


# ---- the app ---------------------------------------------------------------------------------


def make_app(session, token: str | None, loopback: bool):
    """The FastAPI app serving the page and `session`'s API (`session.add_routes(app)`: a TeleopSession, or
    datasets.label_web's LabelSession), behind the Host and token guard."""
    from fastapi import FastAPI, Request  # at call time: keeps fastapi out of start-up
    from fastapi.responses import HTMLResponse, JSONResponse  # at call time: keeps fastapi out of start-up

    page = (STATIC / "index.html").read_bytes()
    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    headers = {
        "Cache-Control": "no-store",
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",  # the token is in the page's URL
        "X-Frame-Options": "DENY",
        "Content-Security-Policy": "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
        "img-src blob: data:; connect-src 'self'",
    }

    def error(status: int, message: str):
        return JSONResponse({"detail": message}, status_code=status, headers=headers)

    @app.middleware("http")
    async def guard(request: Request, call_next):
        if loopback:
            host = request.headers.get("host", "")
            name = host[1:].split("]")[0] if host.startswith("[") else host.rsplit(":", 1)[0]
            if not is_loopback(name):
                return error(
                    400,
                    f"Host {host[:80]!r}: this server answers requests to a loopback address only (127.0.0.1, "
                    "localhost)",
                )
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

    session.add_routes(app)

    return app


class Server:
    """uvicorn serving an app from a background thread, on a socket bound here (so a port in use
    or a bad address fails at once, in one line, and port 0 gets a free port)."""

    def __init__(
        self, session, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, flags: tuple[str, str] = ("--host", "--port")
    ):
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
            family, kind, proto, _, addr = socket.getaddrinfo(
                self.host, self.port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
            )[0]
        except (socket.gaierror, UnicodeError) as err:
            raise WebError(
                f"{host_flag}={self.host}: not an address to listen on ({getattr(err, 'strerror', None) or err})"
            ) from None
        sock = socket.socket(family, kind, proto)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
            sock.listen(64)
        except OSError as err:
            sock.close()
            if err.errno == errno.EADDRINUSE:
                raise WebError(
                    f"{port_flag}={self.port}: in use on {self.host} (another server, or a second session); "
                    "choose another (0: a free one)"
                ) from None
            raise WebError(
                f"{host_flag}={self.host} {port_flag}={self.port}: cannot listen ({err.strerror or err})"
            ) from None
        return sock

    def start(self) -> "Server":
        import uvicorn  # at call time: keeps uvicorn out of start-up

        sock = self._bind()
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(
            make_app(self.session, self.token, self.loopback),
            log_level="warning",
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=3,
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [sock]}, name="foldcell-web", daemon=True
        )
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
        self.waiting: str | None = (
            None  # None (the cell is busy), "done" (an action or the end), "act" (an action only)
        )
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

    def add_routes(self, app) -> None:
        """The teleoperation API: the observation on screen and its image, the person's action or end."""
        from fastapi import Request  # at call time: keeps fastapi out of start-up
        from fastapi.responses import Response  # at call time: keeps fastapi out of start-up

        @app.get("/api/teleop/state")
        def teleop_state():
            return self.state()

        @app.get("/api/teleop/image/{seq}")
        def teleop_image(seq: str):
            return Response(self.image(seq), media_type="image/png")

        @app.post("/api/teleop/action")
        async def teleop_action(request: Request):
            return self.submit_action(await json_body(request))

        @app.post("/api/teleop/end")
        async def teleop_end(request: Request):
            return self.submit_end(await json_body(request))

    def state(self) -> dict:
        with self._cv:
            return {
                "seq": self.seq,
                "width": self.width,
                "height": self.height,
                "waiting": self.waiting,
                "can_end": self.waiting == "done",
                "episode": self.episode,
                "actions": self.actions,
                "total": self.total,
                "coverage": self.coverage,
                "flat": self.flat,
                "primitive": self.primitive,
                "last": self.last,
                "message": self.message,
                "notice": self.notice,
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
        from collect.recording.log import LogError, encode_png  # at call time: keeps cv2, mcap out of start-up
        from collect.recording.run_dir import CollectError

        with self._cv:
            if obs is not self._obs:
                try:
                    png = encode_png(obs.rgb, "human: the observation")
                except LogError as err:
                    raise CollectError(str(err)) from None
                self._obs, self._png = obs, png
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
        seq = integer(body["seq"], "seq")
        if self.waiting is None:
            raise WebError(
                "no observation waits for a decision now (an action is running or an episode is starting); "
                "wait for the next image",
                409,
            )
        if seq != self.seq:
            raise WebError(
                f"seq={seq}: not the observation on the cell now ({self.seq}); the page shows an old image", 409
            )

    def submit_action(self, body: dict) -> dict:
        check_keys(body, "body", ("seq", "pick", "place"))
        with self._cv:
            self._check_seq(body)
            pick = pixel(body["pick"], "pick", self.width, self.height)
            place = pixel(body["place"], "place", self.width, self.height)
            self._decision = Decision("action", pick, place)
            self.waiting, self.notice = None, None
            self.message = f"running action {self.actions + 1} on the cell"
            self._cv.notify_all()
            return {"ok": True, "seq": self.seq}

    def submit_end(self, body: dict) -> dict:
        check_keys(body, "body", ("seq",), ("start",))
        start = body.get("start")
        if start is not None and start not in TELEOP_STARTS:
            raise WebError(
                f"start={json.dumps(start)}: expected one of {list(TELEOP_STARTS)} or null (the policy's own start)",
                422,
            )
        with self._cv:
            self._check_seq(body)
            if self.waiting != "done":
                raise WebError(
                    "this episode cannot end on request: the run does not ask the policy whether it is done "
                    "(--no-stop-at-flat, or an evaluation's stop rule); it ends after its actions",
                    409,
                )
            self._decision = Decision("end", start=start)
            self.waiting = None
            self.message = "starting the next episode"
            self.notice = f"you ended episode {self.episode}" + (f"; the next starts {start}" if start else "")
            self._cv.notify_all()
            return {"ok": True, "seq": self.seq}
