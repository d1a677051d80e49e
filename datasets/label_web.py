"""The labelling page's session: `python -m datasets label DIR --labeler human` and `datasets dagger
--labeler human` (`serve_labelling`) serve a dataset's observations without a human label of the
kind, in dataset order, on collect.interfaces.web's app and page; each observation's labels go through
`datasets.labels.add_labels` (source `human`, the annotator as labeller, the round) when the person
moves on, so stopping the server or closing the browser loses at most the observation on screen;
a re-run resumes at the first unlabelled observation."""

import getpass
import json
import re
import threading
from pathlib import Path
from typing import Any

import numpy as np

from collect.cell import perception as P
from collect.cell.config import ConfigError
from collect.cell.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES
from collect.cell.perception import GarmentPerception
from collect.compose import logged_cell_config, make_cell
from collect.interfaces.web import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    Server,
    WebError,
    check_keys,
    integer,
    json_body,
    number,
    queue_item,
)
from collect.policies.baselines import EdgePullParams, edge_pull_gain
from collect.recording.files import write_atomic
from collect.recording.log import decode_png
from datasets import schema as S
from datasets.labels import add_labels, label_queue, writing

LABEL_KINDS = ("pick", "keypoint", "fold")
MAX_LABELS = 64  # points one observation may get


def _label_point(obj: dict, a: str, b: str, where: str, width: int, height: int) -> tuple[float, float]:
    """A label point, by the dataset's rule (`datasets.schema.point_in_image`: pixel k covers [k - 0.5, k + 0.5))."""
    u, v = number(obj[a], f"{where}.{a}"), number(obj[b], f"{where}.{b}")
    if not S.point_in_image(u, v, width, height):
        raise WebError(
            f"{where}: point {a},{b}=({u:g}, {v:g}) outside the {width}x{height} image; "
            f"expected {S.image_range(width, height)}",
            422,
        )
    return u, v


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
        if kind not in LABEL_KINDS:
            raise WebError(f"--kind={kind!r}: expected one of {list(LABEL_KINDS)}")
        if isinstance(round_, bool) or not isinstance(round_, int) or round_ < 0:
            raise WebError(f"--round={round_!r}: expected a non-negative integer")
        self.out, self.kind, self.name, self.round = Path(out), kind, check_annotator(name), round_
        self.file_name = f"human-{re.sub(r'[^A-Za-z0-9_.-]', '_', self.name)}-r{round_}"
        cols = ["episode_id", "width", "height", "perception", "cell"]
        self._episodes = {
            e["episode_id"]: e for e in S.read_table(self.out / S.EPISODES_FILE, columns=cols).to_pylist()
        }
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
        return {
            "mode": "label",
            "kind": self.kind,
            "annotator": self.name,
            "round": self.round,
            "keypoints": list(KEYPOINT_NAMES),
            "total": len(self.queue),
        }

    def add_routes(self, app) -> None:
        """The labelling API: the observation on screen and its image, AEP's place for a pick, submit and skip."""
        from fastapi import Request  # at call time: keeps fastapi out of start-up
        from fastapi.responses import Response  # at call time: keeps fastapi out of start-up
        from starlette.concurrency import run_in_threadpool  # at call time: keeps fastapi out of start-up

        @app.get("/api/label/state")
        def label_state():
            return self.state()

        @app.get("/api/label/image/{item}")
        def label_image(item: str):
            return Response(self.image(item), media_type="image/png")

        @app.get("/api/label/aep/{item}")
        def label_aep(item: str, u: str = "", v: str = ""):
            return self.aep(item, u, v)

        @app.post("/api/label/submit")
        async def label_submit(request: Request):
            body = await json_body(request)
            return await run_in_threadpool(self.submit, body)

        @app.post("/api/label/skip")
        async def label_skip(request: Request):
            body = await json_body(request)
            return await run_in_threadpool(self.skip, body)

    def state(self) -> dict:
        with self._lock:
            return self._state()

    def _state(self) -> dict:
        current = None
        if self.position < len(self.queue):
            eid, k = self.queue[self.position]
            e = self._episodes[eid]
            current = {
                "item": self.position,
                "episode_id": eid,
                "obs_index": k,
                "width": e["width"],
                "height": e["height"],
            }
        return {
            "kind": self.kind,
            "annotator": self.name,
            "round": self.round,
            "total": len(self.queue),
            "position": self.position,
            "labelled": self.labelled,
            "skipped": self.skipped,
            "labels": self.rows,
            "current": current,
        }

    def image(self, item: str) -> bytes:
        """The log's own PNG bytes of queue item `item`."""
        i = queue_item(item, len(self.queue))
        eid, k = self.queue[i]
        with self._lock:
            return self._image(eid, k)

    def _image(self, eid: str, k: int) -> bytes:
        cached, rows = self._rows_cache
        if cached != eid:
            table = S.read_table(
                self.out / S.TRANSITIONS_DIR / f"{eid}.parquet", columns=["step", "obs_rgb", "next_rgb"]
            ).to_pylist()
            rows = {r["step"]: r["obs_rgb"] for r in table}
            if table:
                rows[table[-1]["step"] + 1] = table[-1]["next_rgb"]
            self._rows_cache = (eid, rows)
        return rows[k]

    def _perception(self, e: dict):
        key = e["perception"] or e["cell"]
        if key not in self._perceptions:
            if e["perception"]:
                self._perceptions[key] = GarmentPerception.from_dict(json.loads(e["perception"]))
            else:  # a dataset from before logs recorded perception: measure it on the logged cell
                try:
                    cell = make_cell(logged_cell_config(json.loads(e["cell"])) if e["cell"] else {})
                except ConfigError as err:  # a dataset's cell config that names another class: refused, not built
                    raise WebError(f"episode {e['episode_id']}: {err}", 422) from None
                try:
                    self._perceptions[key] = cell.perception
                finally:
                    cell.close()
        return self._perceptions[key]

    def aep(self, item: str, u: str, v: str) -> dict:
        """Where AEP's analytic edge pull would place a pick at (u, v) of item `item`."""

        if self.kind != "pick":
            raise WebError(f"the AEP place is shown for pick labels; this session labels {self.kind}", 409)
        i = queue_item(item, len(self.queue))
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
        e = self._episodes[eid]
        w, h = e["width"], e["height"]
        if not isinstance(labels, list):
            raise WebError(f"labels={json.dumps(labels)[:60]}: expected a list", 422)
        if not labels:
            raise WebError("labels: empty; mark at least one point, or skip the observation", 422)
        if len(labels) > MAX_LABELS:
            raise WebError(f"labels: {len(labels)} of them; at most {MAX_LABELS} per observation", 422)
        base = {
            "episode_id": eid,
            "obs_index": k,
            "kind": self.kind,
            "source": "human",
            "labeler": self.name,
            "round": self.round,
        }
        rows, names = [], set()
        for j, lab in enumerate(labels):
            where = f"labels[{j}]"
            if self.kind == "pick":
                check_keys(lab, where, ("u", "v"))
                u, v = _label_point(lab, "u", "v", where, w, h)
                rows.append({**base, "u": u, "v": v, "visible": True})
            elif self.kind == "fold":
                check_keys(lab, where, ("u", "v", "u2", "v2"))
                u, v = _label_point(lab, "u", "v", where, w, h)
                u2, v2 = _label_point(lab, "u2", "v2", where, w, h)
                rows.append({**base, "u": u, "v": v, "u2": u2, "v2": v2, "visible": True})
            else:
                check_keys(lab, where, ("name", "u", "v", "visible"))
                name = lab["name"]
                if name not in KEYPOINT_CLASSES:
                    raise WebError(f"{where}.name={json.dumps(name)[:60]}: expected one of {list(KEYPOINT_NAMES)}", 422)
                if name in names:
                    raise WebError(f"{where}.name={name!r}: marked twice; each keypoint at most once", 422)
                names.add(name)
                if not isinstance(lab["visible"], bool):
                    raise WebError(f"{where}.visible={json.dumps(lab['visible'])[:20]}: expected true or false", 422)
                u, v = _label_point(lab, "u", "v", where, w, h)
                rows.append(
                    {
                        **base,
                        "u": u,
                        "v": v,
                        "keypoint_class": KEYPOINT_CLASSES[name],
                        "keypoint_name": name,
                        "visible": lab["visible"],
                    }
                )
        return rows

    def _current(self, body: dict) -> tuple[str, int]:
        item = integer(body["item"], "item")
        if self.position >= len(self.queue):
            raise WebError(f"item={item}: the queue is done; nothing is on screen", 409)
        if item != self.position:
            raise WebError(f"item={item}: not the observation on screen ({self.position}); reload the page", 409)
        return self.queue[item]

    def submit(self, body: dict) -> dict:
        """Write the observation's labels (validated whole first: a refusal writes nothing), move on."""
        check_keys(body, "body", ("item", "labels"))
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
        check_keys(body, "body", ("item",))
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
        if not self.journal.is_dir():
            return 0
        todo = set(label_queue(self.out, self.kind, "human", episode_ids))
        rows = []
        for f in sorted(self.journal.glob(f"{self.kind}-*.json")):
            try:
                got = json.loads(f.read_text())["rows"]
            except (OSError, ValueError, KeyError, TypeError) as err:
                raise S.DatasetError(
                    f"{f}: an unreadable label journal entry ({err}); move it away to go on without it"
                ) from None
            if got and (got[0].get("episode_id"), got[0].get("obs_index")) in todo:
                rows += got
        if rows:
            add_labels(self.out, rows, self.file_name)
        return len(rows)

    def summary(self) -> dict:
        with self._lock:
            return {
                "kind": self.kind,
                "annotator": self.name,
                "round": self.round,
                "observations": len(self.queue),
                "labelled": self.labelled,
                "skipped": self.skipped,
                "remaining": len(self.queue) - self.position,
                "labels": self.rows + self.replayed,
                "replayed": self.replayed,
            }


def serve_labelling(
    out: Path,
    kind: str = "pick",
    name: str | None = None,
    round_: int = 0,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    episode_ids=None,
    journal: Path | None = None,
) -> dict:
    """Serve the labelling page for dataset `out` until its queue is done (each observation labelled
    or skipped); returns the session's figures. Holds the dataset for writing throughout. Ctrl-C
    ends it early (KeyboardInterrupt): what the person moved on from is written."""
    try:
        name = check_annotator(name)
        with writing(Path(out)) as out:
            session = LabelSession(out, kind, name, round_, episode_ids, journal)
            if session.finished.is_set():
                print(f"label: {out}: every observation has a human {kind} label; nothing to serve", flush=True)
                return session.summary()
            server = Server(session, host, port).start()
            try:
                print(
                    f"label: {len(session.queue)} observations of {out} to label ({kind}, as {name!r}, "
                    f"round {round_}); open {server.url}",
                    flush=True,
                )
                while not session.finished.wait(0.5):  # Ctrl-C and SIGTERM reach this thread
                    pass
            finally:
                server.stop()
            return session.summary()
    except WebError as err:
        raise S.DatasetError(str(err)) from None
