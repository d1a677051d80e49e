"""Real-browser tests of the pages of collect/interfaces/web.py: Debian's chromium driven by Playwright for Python.

Playwright's own browser download is not used (nor reachable here): it drives /usr/bin/chromium
(Debian's package, which scripts/setup.sh installs), started headless with a fresh profile. A
missing chromium or playwright fails the test with what to install; it never skips.

The commands under test (`python -m collect human`, `python -m datasets label ... --labeler human`)
run as real processes; `Served` reads the URL they print.
"""

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("FOLDCELL_CHROMIUM", "/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
WAIT_MS = 120_000  # a safety net for a hung page, never a measure: the sim cell's steps take what they take
SCREENSHOTS = ROOT / "docs" / "images"


@contextmanager
def browser_page(tmp_path: Path, width: int = 1100, height: int = 620):
    """A page of a fresh headless chromium; page errors (JavaScript exceptions) fail the test."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(
            f"{CHROMIUM}: no chromium; these tests drive Debian's package: "
            "apt-get install chromium (scripts/setup.sh does)"
        )
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("playwright (Python) is not installed: pip install -e '.[dev]' (scripts/setup.sh does)")
    errors: list[str] = []
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"),
            executable_path=CHROMIUM,
            args=FLAGS,
            headless=True,
            viewport={"width": width, "height": height},
        )
        try:
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            page.set_default_timeout(WAIT_MS)
            page.on("pageerror", lambda err: errors.append(str(err)))
            yield page
        finally:
            ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def wait_for(page, selector: str) -> None:
    """Until the page's <body> matches `selector` (its data-* attributes say what it shows)."""
    page.wait_for_selector(selector, state="attached")


def screenshot(page, name: str, tmp_path: Path) -> Path:
    """A screenshot of the page: into docs/images/ with FOLDCELL_SCREENSHOTS=1 (the README's), else tmp_path."""
    path = (SCREENSHOTS if os.environ.get("FOLDCELL_SCREENSHOTS") == "1" else tmp_path) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    assert path.stat().st_size > 0
    return path


class Served:
    """A command that serves a page: its stdout read line by line in the background, its stderr into a file."""

    def __init__(self, cmd: list, tmp_path: Path, name: str = "served"):
        self.stderr_path = tmp_path / f"{name}.stderr"
        self._stderr = open(self.stderr_path, "w")
        env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
        # SIGINT as a terminal delivers it, even when pytest itself runs as a background job (which
        # starts its children with SIGINT ignored, and Python then never raises KeyboardInterrupt).
        self.proc = subprocess.Popen(
            [str(c) for c in cmd],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            env=env,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        self.lines: queue.Queue = queue.Queue()
        self.stdout: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.stdout.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def url(self) -> str:
        """The URL the command printed (the first http:// on a line of its stdout)."""
        while True:
            try:
                line = self.lines.get(timeout=WAIT_MS / 1000)
            except queue.Empty:
                pytest.fail(f"no URL printed; stdout: {''.join(self.stdout)}")
            if line is None:
                self.proc.wait()
                pytest.fail(f"exited {self.proc.returncode} before printing a URL; stderr: {self.stderr()[-2000:]}")
            m = re.search(r"http://\S+", line)
            if m:
                return m.group(0)

    def stderr(self) -> str:
        return self.stderr_path.read_text()  # the child writes it (unbuffered); this process never does

    def wait(self) -> int:
        code = self.proc.wait(timeout=WAIT_MS / 1000)
        self._stderr.close()
        return code

    def interrupt(self) -> int:
        """Ctrl-C, as a person stops it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._stderr.close()


def http(
    url: str, body=None, headers: dict | None = None, raw: bytes | None = None, content_type: str = "application/json"
):
    """(status, parsed JSON or bytes) of a real HTTP request; a 4xx or 5xx is returned, not raised."""
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(
        url, data=data, headers={**({"Content-Type": content_type} if data is not None else {}), **(headers or {})}
    )
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            status, payload, ctype = r.status, r.read(), r.headers.get("content-type", "")
    except urllib.error.HTTPError as err:
        status, payload, ctype = err.code, err.read(), err.headers.get("content-type", "")
    return status, (json.loads(payload) if ctype.startswith("application/json") else payload)


def python_module(*args) -> list:
    return [sys.executable, "-m", *args]
