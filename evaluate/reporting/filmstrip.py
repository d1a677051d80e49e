"""`filmstrip-<algorithm>.png`: the observations of an algorithm's median trial, side by side.

One function for flattening and folding (`write_filmstrip`): the trial's observations o_0 .. o_T
from its log alone, each at half size under a caption (`o_t` and its coverage), in one row; a
trial longer than `MAX_FRAMES` observations shows `MAX_FRAMES` of them evenly spaced, o_0 and o_T
always among them. Which trial is the median is the caller's ranking (`median_trial`):
flattening ranks by actions to C (the maximum when never reached), then the highest coverage;
folding by IoU. The PNG is a function of the log alone, so a run and `report` write the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from collect.recording.files import write_atomic
from collect.recording.log import LogError, decode_png, read_episode, read_rgb_png
from evaluate.running.settings import EvaluationError

MAX_FRAMES = 12
CAPTION_PX = 22
GAP_PX = 4  # white between two observations


def filmstrip_name(algorithm: str) -> str:
    return f"filmstrip-{algorithm}.png"


def median_trial(keyed: list[tuple]) -> object:
    """The last element of the median item of `keyed` (tuples sorted as given, the upper median
    of an even count): e.g. [(iou, trial, what)] -> `what` of the median trial by IoU."""
    ranked = sorted(keyed, key=lambda t: t[:-1])
    return ranked[len(ranked) // 2][-1]


def shown(n: int, most: int = MAX_FRAMES) -> list[int]:
    """Indices of the observations shown of n: all of them, or `most` evenly spaced with the first and last."""
    if n <= most:
        return list(range(n))
    return sorted({int(round(k)) for k in np.linspace(0, n - 1, most)})


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    band = np.zeros((CAPTION_PX, img.shape[1], 3), np.uint8)
    cv2.putText(band, text, (4, CAPTION_PX - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([band, img], axis=0)


def trial_observations(log: Path) -> tuple[list[np.ndarray], list[float | None]]:
    """o_0 .. o_T of a complete trial log (RGB) and their logged coverage (fraction of the flat shirt)."""
    try:
        ep = read_episode(log, salvage=False)
        if not ep.steps:
            return [decode_png(read_rgb_png(log, 0), f"{log} observation 0")], [None]
    except (LogError, OSError, ValueError) as err:
        raise EvaluationError(f"{log}: a complete-looking trial log that does not read ({err})") from err
    frames = [ep.steps[0].observation.rgb] + [s.next_observation.rgb for s in ep.steps]
    coverage = [float(ep.steps[0].record["coverage_before"])] + [float(s.record["coverage_after"]) for s in ep.steps]
    return frames, coverage


def write_filmstrip(path: Path, log: Path) -> str:
    """The filmstrip of the trial logged in `log`, written to `path` (through a temporary file); its name."""
    frames, coverage = trial_observations(log)
    tiles = []
    for t in shown(len(frames)):
        f = frames[t]
        small = cv2.resize(f, (f.shape[1] // 2, f.shape[0] // 2), interpolation=cv2.INTER_AREA)[..., ::-1]  # BGR
        tiles.append(
            _caption(
                np.ascontiguousarray(small), f"o_{t}" + ("" if coverage[t] is None else f"  {100 * coverage[t]:.1f} %")
            )
        )
    gap = np.full((tiles[0].shape[0], GAP_PX, 3), 255, np.uint8)
    ok, png = cv2.imencode(".png", np.concatenate([x for t in tiles for x in (t, gap)][:-1], axis=1))
    if not ok:
        raise EvaluationError(f"{path}: OpenCV could not encode the filmstrip")
    path = Path(path)
    write_atomic(path, png.tobytes())
    return path.name
