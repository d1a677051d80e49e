"""Teleoperation in a real browser: `python -m collect human` on the sim cell, driven from its page.

The person's clicks (pick, place, undo, drag), the confirming key, reset and end episode reach the
cell through the human policy inside the normal collector, and land in its MCAP episode logs.
"""

import numpy as np
from sim_perception import garment_mask
from web_browser import Served, browser_page, http, python_module, screenshot, wait_for

from collect.recording.log import decode_png, read_episode


def _garment_pixel(url: str, seq: int) -> tuple[int, int]:
    """A pixel well inside the garment of the observation on the cell (from the page's own image)."""
    status, png = http(f"{url}api/teleop/image/{seq}")
    assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
    mask = garment_mask(decode_png(png))
    vs, us = np.nonzero(mask)
    i = int(np.argmin((us - us.mean()) ** 2 + (vs - vs.mean()) ** 2))  # the garment pixel nearest its centre of mass
    return int(us[i]), int(vs[i])


def test_teleop_clicks_and_a_key_run_actions_on_the_sim_cell_and_they_are_logged(tmp_path):
    out = tmp_path / "run"
    served = Served(
        python_module(
            "collect",
            "human",
            "--n",
            "2",
            "--out",
            out,
            "policy.port=0",
            "primitives.crumple_drops=2",
            "policy.end_at_flat=false",
        ),
        tmp_path,
        "collect",
    )
    try:
        url = served.url()
        assert url.startswith("http://127.0.0.1:") and "token" not in url  # loopback: no token
        with browser_page(tmp_path) as page:
            page.goto(url)
            wait_for(page, "body[data-seq='1'][data-waiting='done']")  # the crumpled start, waiting for the person
            canvas = page.locator("#canvas")
            u, v = _garment_pixel(url, 1)
            canvas.click(position={"x": u, "y": v})  # the pick
            canvas.click(position={"x": u + 90, "y": v + 5})  # a place, then undone
            wait_for(page, "body[data-marks='2']")
            page.keyboard.press("u")
            wait_for(page, "body[data-marks='1']")
            canvas.click(position={"x": u - 120, "y": v + 40})  # the place
            wait_for(page, "body[data-marks='2']")
            screenshot(page, "gui-teleop.png", tmp_path)

            # a malformed or stale action is refused in one line and runs nothing
            status, body = http(f"{url}api/teleop/action", {"seq": 1, "pick": [700, 10], "place": [10, 10]})
            assert (
                status == 422
                and body["detail"] == "pick=(700, 10): outside the 640x360 image; expected u in [0, 639], v in [0, 359]"
            )
            status, body = http(f"{url}api/teleop/action", {"seq": 7, "pick": [10, 10], "place": [20, 20]})
            assert status == 409 and "seq=7: not the observation on the cell now (1)" in body["detail"]
            status, body = http(f"{url}api/teleop/end", {"seq": 1, "start": "upside_down"})
            assert status == 422 and "start=\"upside_down\": expected one of ['crumpled', 'flat']" in body["detail"]
            assert http(f"{url}api/teleop/state")[1]["total"] == 0

            page.keyboard.press("Enter")  # runs the pick and place on the cell
            wait_for(page, "body[data-seq='2'][data-waiting='done'][data-actions='1']")
            page.keyboard.press("f")  # ends episode 0; the next starts flat
            wait_for(page, "body[data-seq='3'][data-waiting='done']")
            state = http(f"{url}api/teleop/state")[1]
            assert state["episode"] == 2 and state["actions"] == 0 and state["coverage"] > 0.96

            u2, v2 = _garment_pixel(url, 3)  # a drag from the pick to the place
            box = canvas.bounding_box()
            page.mouse.move(box["x"] + u2, box["y"] + v2)
            page.mouse.down()
            page.mouse.move(box["x"] + u2 + 60, box["y"] + v2 + 20, steps=4)
            page.mouse.up()
            wait_for(page, "body[data-marks='2']")
            page.keyboard.press("Enter")
            wait_for(
                page, "body[data-seq='4'][data-waiting='done'][data-actions='2']"
            )  # the run's last action: the page still asks
            page.keyboard.press("e")  # ends the episode, and with it the run
            assert served.wait() == 0, served.stderr()[-2000:]
            wait_for(page, "body[data-done='1']")  # the page says the server has gone
        assert "collecting with --workers 1" in served.stderr()
    finally:
        served.close()

    first, second = (read_episode(out / "episodes" / f"episode-00000{i}.mcap") for i in (0, 1))
    assert first.summary["transitions"] == "1" and second.summary["transitions"] == "1"
    (a,), (b,) = first.steps, second.steps
    # pixel centres at integers: a click at canvas position x is image coordinate x - 0.5
    assert a.action["pick_px"] == [u - 0.5, v - 0.5] and a.action["place_px"] == [u - 120.5, v + 39.5]
    assert (
        a.action["primitive"] == "flatten"
        and a.action["policy"] == "human"
        and a.action["policy_info"] == {"by": "human"}
    )
    assert a.action["grasped"] > 0 and a.record["coverage_before"] < 0.96  # it grasped the crumpled shirt
    assert b.action["pick_px"] == [u2 - 0.5, v2 - 0.5] and b.action["place_px"] == [u2 + 59.5, v2 + 19.5]
    assert b.record["coverage_before"] > 0.96  # the flat start the person asked for
    assert first.config["policy_params"]["name"] == "human"
