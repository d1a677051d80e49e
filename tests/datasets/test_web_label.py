"""Labelling in a real browser: `python -m datasets label DIR --labeler human` and `datasets dagger
--labeler human` served to Debian's chromium, the test clicking on the canvas like a person.

The labels land in the dataset through add_labels (`datasets validate` passes), a re-run resumes at
the first unlabelled observation, a remote address needs the printed token, and a malformed body
is refused with a 4xx naming the problem while nothing is written.
"""

import json
import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from sim_perception import default_perception
from web_browser import (
    ROOT,
    Served,
    browser_page,
    http,
    python_module,
    screenshot,
    wait_for,
)

from collect.cell import perception as P
from collect.policies.baselines import EdgePullParams, edge_pull_gain
from collect.recording.log import decode_png
from datasets import schema as S
from datasets.build import build


@pytest.fixture
def dataset(run_dir, tmp_path):
    out = tmp_path / "ds"
    build([run_dir], out, ["test"])
    return out


def _labels(ds: Path) -> list[dict]:
    files = sorted((ds / S.LABELS_DIR).glob("*.parquet"))
    return [r for f in files for r in pq.read_table(f).to_pylist()]


def _validate(ds: Path) -> None:
    r = subprocess.run(python_module("datasets", "validate", ds), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().endswith("valid"), r.stdout + r.stderr


def _label(ds: Path, tmp_path: Path, kind: str, *extra, name: str = "label") -> Served:
    return Served(
        python_module("datasets", "label", ds, "--labeler", "human", "--kind", kind, "--port", "0", *extra),
        tmp_path,
        name,
    )


def _garment_points(url: str, item: int, n: int) -> tuple[list[tuple[int, int]], np.ndarray]:
    """`n` canvas positions on the garment of queue item `item`, spread along it, and its mask."""
    status, png = http(f"{url}api/label/image/{item}")
    assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
    mask = default_perception().mask(decode_png(png))
    vs, us = np.nonzero(
        cv2.erode(mask.astype(np.uint8), np.ones((9, 9), np.uint8), borderValue=0)
    )  # inside it, off the image's edge
    order = np.argsort(us)
    picks = [order[int(len(order) * (j + 1) / (n + 1))] for j in range(n)]
    return [(int(us[i]), int(vs[i])) for i in picks], mask


def _queue(ds: Path) -> list[tuple[str, int]]:
    from datasets.labels import label_queue

    return label_queue(ds, "pick")


def _stop(served: Served) -> None:
    code = served.interrupt()
    assert code == 130 and "the labels of every observation you moved on from are written" in served.stderr(), (
        served.stderr()[-2000:]
    )


def test_pick_labels_clicked_on_the_canvas_enter_the_dataset_and_a_rerun_resumes(dataset, tmp_path):
    queue = _queue(dataset)
    assert len(queue) == 10  # 7 transitions in 3 episodes: 10 observations
    served = _label(dataset, tmp_path, "pick", "--name", "alice")
    try:
        url = served.url()
        assert url.startswith("http://127.0.0.1:") and "token" not in url
        with browser_page(tmp_path) as page:
            page.goto(url)
            wait_for(page, "body[data-ready='1'][data-item='0']")
            canvas = page.locator("#canvas")
            points, mask = _garment_points(url, 0, 2)
            for x, y in points:
                canvas.click(position={"x": x, "y": y})
            wait_for(page, "body[data-marks='2'][data-aep='2']")  # each pick's AEP place came back and is drawn
            screenshot(page, "gui-label-pick.png", tmp_path)
            # the place shown is AEP's analytic edge pull for that pick, on this observation
            x, y = points[0]
            aep = http(f"{url}api/label/aep/0?u={x - 0.5}&v={y - 0.5}")[1]
            k = edge_pull_gain(EdgePullParams(), P.coverage_px(mask) / default_perception().flat_px)
            want = np.clip(P.edge_pull_place(mask, (x - 0.5, y - 0.5), k), [0, 0], [639, 359])
            assert np.allclose(aep["place"], want) and aep["k"] == k
            page.keyboard.press("Enter")  # written; next
            wait_for(page, "body[data-ready='1'][data-item='1']")
            page.keyboard.press("s")  # skipped: stays unlabelled
            wait_for(page, "body[data-ready='1'][data-item='2']")
            page.keyboard.press("Enter")  # nothing marked: refused on the page, nothing written
            assert "nothing marked" in page.locator("#message").inner_text()
            ((x2, y2),), _ = _garment_points(url, 2, 1)
            canvas.click(position={"x": x2 + 30, "y": y2})
            page.keyboard.press("Backspace")  # undo
            wait_for(page, "body[data-marks='0']")
            canvas.click(position={"x": x2, "y": y2})
            wait_for(page, "body[data-marks='1']")
            page.keyboard.press("n")
            wait_for(page, "body[data-ready='1'][data-item='3']")
            assert "4 of 10" in page.locator("#figures").inner_text()
        _stop(served)  # Ctrl-C with observation 3 on screen
    finally:
        served.close()

    rows = _labels(dataset)
    assert sorted((r["episode_id"], r["obs_index"], r["u"], r["v"]) for r in rows) == sorted(
        [(*queue[0], x - 0.5, y - 0.5) for x, y in points] + [(*queue[2], x2 - 0.5, y2 - 0.5)]
    )
    assert all(
        r["kind"] == "pick"
        and r["source"] == "human"
        and r["labeler"] == "alice"
        and r["round"] == 0
        and r["u2"] is None
        for r in rows
    )
    assert json.loads((dataset / S.MANIFEST_FILE).read_text())["counts"]["labels"] == 3
    _validate(dataset)

    again = _label(dataset, tmp_path, "pick", "--name", "alice", name="again")
    try:
        url = again.url()
        state = http(f"{url}api/label/state")[1]
        assert state["total"] == 8 and state["current"]["item"] == 0  # resumes at the first unlabelled: the skipped one
        assert (state["current"]["episode_id"], state["current"]["obs_index"]) == queue[1]
        _stop(again)
    finally:
        again.close()


def test_keypoints_marked_visible_occluded_or_skipped_and_fold_pairs(dataset, tmp_path):
    served = _label(dataset, tmp_path, "keypoint", "--name", "bob", "--round", "2", name="kp")
    try:
        url = served.url()
        with browser_page(tmp_path) as page:
            page.goto(url)
            wait_for(page, "body[data-ready='1'][data-item='0']")
            canvas = page.locator("#canvas")
            _, mask = _garment_points(url, 0, 1)
            vs, us = np.nonzero(cv2.erode(mask.astype(np.uint8), np.ones((9, 9), np.uint8), borderValue=0))
            a, b, c = (
                (int(us[i]), int(vs[i])) for i in (np.argmin(vs), np.argmin(us), np.argmax(vs))
            )  # its top, left and bottom
            canvas.click(position={"x": a[0], "y": a[1]})  # collar, visible
            canvas.click(position={"x": b[0], "y": b[1]})  # left sleeve ...
            page.keyboard.press("o")  # ... occluded
            page.keyboard.press("k")  # right sleeve: skipped
            canvas.click(position={"x": c[0], "y": c[1]})  # left base, visible
            page.keyboard.press("k")  # right base: skipped
            wait_for(page, "body[data-marks='3']")
            screenshot(page, "gui-label-keypoint.png", tmp_path)
            page.keyboard.press("Enter")
            wait_for(page, "body[data-ready='1'][data-item='1']")
        _stop(served)
    finally:
        served.close()
    rows = sorted(_labels(dataset), key=lambda r: r["keypoint_class"])
    assert [(r["keypoint_name"], r["keypoint_class"], r["visible"], r["u"], r["v"]) for r in rows] == [
        ("collar", 0, True, a[0] - 0.5, a[1] - 0.5),
        ("left_sleeve", 1, False, b[0] - 0.5, b[1] - 0.5),
        ("left_base", 2, True, c[0] - 0.5, c[1] - 0.5),
    ]
    assert all(
        r["kind"] == "keypoint" and r["source"] == "human" and r["labeler"] == "bob" and r["round"] == 2 for r in rows
    )

    served = _label(dataset, tmp_path, "fold", "--name", "bob", name="fold")
    try:
        url = served.url()
        with browser_page(tmp_path) as page:
            page.goto(url)
            wait_for(
                page, "body[data-ready='1'][data-item='0']"
            )  # a fold session has its own queue: observation 0 again
            canvas = page.locator("#canvas")
            for x, y in [(200, 150), (400, 160), (220, 250)]:  # pick, place, pick
                canvas.click(position={"x": x, "y": y})
            page.keyboard.press("Enter")
            assert "a fold pick without its place" in page.locator("#message").inner_text()
            canvas.click(position={"x": 410, "y": 240})
            wait_for(page, "body[data-marks='2']")
            page.keyboard.press("Enter")
            wait_for(page, "body[data-ready='1'][data-item='1']")
        _stop(served)
    finally:
        served.close()
    folds = sorted((r["u"], r["v"], r["u2"], r["v2"]) for r in _labels(dataset) if r["kind"] == "fold")
    assert folds == [(199.5, 149.5, 399.5, 159.5), (219.5, 249.5, 409.5, 239.5)]
    _validate(dataset)


def test_a_remote_address_needs_the_printed_token_on_every_request(dataset, tmp_path):
    served = _label(dataset, tmp_path, "pick", "--host", "0.0.0.0", name="remote")
    try:
        url = served.url()
        m = re.fullmatch(r"http://[^/]+:(\d+)/\?token=([\w-]+)", url)
        assert m, url
        base, token = f"http://127.0.0.1:{m.group(1)}/", m.group(2)
        before = sorted(p.name for p in (dataset / S.LABELS_DIR).iterdir())
        for path in ("", "api/session", "api/label/state", "api/label/image/0", "api/label/aep/0?u=10&v=10"):
            status, body = http(base + path)
            assert status == 401 and body["detail"].startswith("no token"), (path, status, body)
            assert http(base + path, headers={"X-Foldcell-Token": token + "x"})[0] == 401
        status, body = http(base + "api/label/submit", {"item": 0, "labels": [{"u": 10, "v": 10}]})
        assert status == 401 and sorted(p.name for p in (dataset / S.LABELS_DIR).iterdir()) == before
        assert http(base + "api/session", headers={"X-Foldcell-Token": token})[0] == 200
        assert http(base + f"api/label/state?token={token}")[0] == 200
        with browser_page(tmp_path) as page:  # the page carries the token of its URL on each of its requests
            page.goto(f"{base}?token={token}")
            wait_for(page, "body[data-ready='1'][data-item='0']")
        _stop(served)
    finally:
        served.close()


def test_malformed_label_bodies_get_a_4xx_naming_the_problem_and_write_nothing(dataset, tmp_path):
    served = _label(dataset, tmp_path, "keypoint", name="bad")
    try:
        url = served.url()
        labels = dataset / S.LABELS_DIR
        before = (sorted(p.name for p in labels.iterdir()), (dataset / S.MANIFEST_FILE).read_bytes())
        kp = {"name": "collar", "u": 100.0, "v": 100.0, "visible": True}
        cases = [
            (
                {"item": 0, "labels": [{**kp, "u": 640.0}]},
                422,
                "labels[0]: point u,v=(640, 100) outside the 640x360 image; expected u in [-0.5, 639.5), v in [-0.5, "
                "359.5)",
            ),
            (
                {"item": 0, "labels": [{**kp, "name": "elbow"}]},
                422,
                "labels[0].name=\"elbow\": expected one of ['collar', 'left_sleeve', 'right_sleeve', 'left_base', "
                "'right_base']",
            ),
            (
                {"item": 0, "labels": [kp, {**kp, "u": 50.0}]},
                422,
                "labels[1].name='collar': marked twice; each keypoint at most once",
            ),
            ({"item": 0, "labels": [{**kp, "visible": "yes"}]}, 422, 'labels[0].visible="yes": expected true or false'),
            (
                {"item": 0, "labels": [{**kp, "kind": "pick"}]},
                422,
                "labels[0]: unknown key(s) ['kind']; expected name, u, v, visible",
            ),
            ({"item": 0, "labels": [{**kp, "v": None}]}, 422, "labels[0].v=null: expected a finite number"),
            ({"item": 0, "labels": []}, 422, "labels: empty; mark at least one point, or skip the observation"),
            ({"item": 4, "labels": [kp]}, 409, "item=4: not the observation on screen (0); reload the page"),
            ({"item": 0}, 422, "body: missing labels"),
            (
                {"item": 0, "labels": [kp], "path": "/etc/passwd"},
                422,
                "body: unknown key(s) ['path']; expected item, labels",
            ),
        ]
        for body, status, detail in cases:
            got = http(f"{url}api/label/submit", body)
            assert got == (status, {"detail": detail}), body
        assert http(f"{url}api/label/submit", raw=b'{"item": 0, "labels": [{"name": "collar", "u": NaN')[0] == 400
        assert http(f"{url}api/label/submit", raw=b"item=0", content_type="application/x-www-form-urlencoded") == (
            415,
            {"detail": "content-type 'application/x-www-form-urlencoded': expected application/json"},
        )
        # only the served queue's observations: by position, never by path
        assert http(f"{url}api/label/image/10") == (
            404,
            {"detail": "observation '10': not one this server serves (0 .. 9)"},
        )
        assert http(f"{url}api/label/image/..%2Fmanifest.json")[0] == 404
        assert http(f"{url}api/label/image/0", headers={"Host": "attacker.example:80"})[0] == 400  # no DNS rebinding
        assert http(f"{url}api/label/aep/0?u=1&v=1")[0] == 409  # a keypoint session shows no AEP place
        assert (sorted(p.name for p in labels.iterdir()), (dataset / S.MANIFEST_FILE).read_bytes()) == before
        assert http(f"{url}api/label/state")[1]["position"] == 0
        _stop(served)
    finally:
        served.close()


def test_a_dagger_round_pauses_for_a_person_and_a_stopped_one_keeps_the_labels(tmp_path):
    out, runs = tmp_path / "v0", tmp_path / "runs"
    cmd = python_module(
        "datasets",
        "dagger",
        "--out",
        out,
        "--round",
        "0",
        "--policy",
        "rand",
        "--n",
        "2",
        "--labeler",
        "human",
        "--kind",
        "pick",
        "--name",
        "carol",
        "--port",
        "0",
        "--runs",
        runs,
        "primitives.crumple_drops=2",
    )

    def label_one(page, item: int) -> tuple[float, float]:
        wait_for(page, f"body[data-ready='1'][data-item='{item}']")
        ((x, y),), _ = _garment_points(url, item, 1)
        page.locator("#canvas").click(position={"x": x, "y": y})
        page.keyboard.press("Enter")
        return x - 0.5, y - 0.5

    served = Served(cmd, tmp_path, "dagger")
    try:
        url = served.url()
        with browser_page(tmp_path) as page:
            page.goto(url)
            first = label_one(page, 0)
            wait_for(page, "body[data-ready='1'][data-item='1']")
        code = served.interrupt()  # the round stops in its labelling step: no version is written ...
        assert code == 130 and not out.exists(), served.stderr()[-2000:]
    finally:
        served.close()

    again = Served(cmd, tmp_path, "dagger-again")  # ... and the same command goes on where the person was
    try:
        url = again.url()
        assert http(f"{url}api/label/state")[1]["total"] == 2  # 3 observations, 1 labelled before the stop
        with browser_page(tmp_path) as page:
            page.goto(url)
            rest = [label_one(page, 0), label_one(page, 1)]
            wait_for(page, "body[data-done='1']")
        assert again.wait() == 0, again.stderr()[-2000:]
        assert "round 0:" in "".join(again.stdout) and "+3 labels" in "".join(again.stdout)
    finally:
        again.close()
    rows = _labels(out)
    assert sorted((r["u"], r["v"]) for r in rows) == sorted([first, *rest])
    assert all(
        r["source"] == "human" and r["labeler"] == "carol" and r["round"] == 0 and r["kind"] == "pick" for r in rows
    )
    manifest = json.loads((out / S.MANIFEST_FILE).read_text())
    assert manifest["rounds"][0]["labeler"] == "human" and manifest["rounds"][0]["labels"] == 3
    _validate(out)
