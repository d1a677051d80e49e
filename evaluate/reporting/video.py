"""`--video`: an MP4 of each trial, made from its episode log alone.

`DIR/videos/<algorithm>/trial-<i>.mp4` shows the trial's observations o_0 .. o_T at 2 frames per
second: frame t is o_t with the action a_t taken from it drawn (pick: green dot, place: red dot,
an arrow between them), under a banner with the trial, the coverage of o_t and the action (its
primitive, e.g. a drop, and why the policy chose it); the last frame is o_T with how the trial
ended. OpenCV's VideoWriter (MPEG-4 Part 2, `mp4v`, no external encoder) writes it. A video newer
than its log is kept; `report --video` makes any that are missing.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from collect.recording.files import replacing
from collect.recording.log import LogError, decode_png, read_episode, read_rgb_png
from collect.recording.run_dir import EPISODES_DIR, episode_name
from evaluate.running.settings import EvaluationError

VIDEOS_DIR = "videos"
FPS = 2
FOURCC = "mp4v"

GREEN, RED, YELLOW, WHITE, BLACK = (0, 200, 0), (0, 0, 230), (0, 220, 255), (255, 255, 255), (0, 0, 0)  # BGR


def video_path(out: Path, algorithm: str, trial: int) -> Path:
    return Path(out) / VIDEOS_DIR / algorithm / f"trial-{trial}.mp4"


def _point(p) -> tuple[int, int] | None:
    if p is None:
        return None
    return int(round(float(p[0]))), int(round(float(p[1])))


BANNER_LINES, LINE_PX = 3, 20


def _with_banner(img: np.ndarray, lines: list[str]) -> np.ndarray:
    """The image below a black banner of BANNER_LINES text lines (every frame the same size)."""
    banner = np.zeros((8 + LINE_PX * BANNER_LINES, img.shape[1], 3), np.uint8)
    for k, line in enumerate(lines[:BANNER_LINES]):
        cv2.putText(banner, line, (6, 18 + LINE_PX * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, WHITE, 1, cv2.LINE_AA)
    return np.concatenate([banner, img], axis=0)


def draw_frame(rgb: np.ndarray, title: str, coverage: str, action: dict | None, ended: str | None = None) -> np.ndarray:
    """One frame (BGR): the observation, the action taken from it drawn, a banner above with the
    coverage and the action."""
    img = np.ascontiguousarray(rgb[..., ::-1]).copy()
    lines = [title, coverage]
    if action is not None:
        prim = str(action.get("primitive", "?"))
        pick, place = _point(action.get("pick_px")), _point(action.get("place_px"))
        if pick is not None and place is not None:
            cv2.arrowedLine(img, pick, place, YELLOW, 2, cv2.LINE_AA, tipLength=0.08)
        if pick is not None:
            cv2.circle(img, pick, 6, GREEN, -1, cv2.LINE_AA)
        if place is not None:
            cv2.circle(img, place, 6, RED, -1, cv2.LINE_AA)
        info = action.get("policy_info") or {}
        why = info.get("reason") or info.get("pick") if isinstance(info, dict) else None
        lines.append(
            f"action: {prim}"
            + (f" ({why})" if why else "")
            + ("" if pick is None else f"  pick {pick} -> place {place}")
        )
    elif ended is not None:
        lines.append(f"end: {ended}")
    return _with_banner(img, lines)


def trial_frames(path: Path, algorithm: str) -> list[np.ndarray]:
    """The frames of one trial's video, from its complete log."""
    try:
        ep = read_episode(path, salvage=False)
    except (LogError, OSError, ValueError) as err:
        raise EvaluationError(
            f"{path}: a complete-looking trial log that does not read ({err}); move it away and re-run"
        ) from err
    trial = int(ep.metadata["episode_index"])
    ended = ep.summary.get("ended", "")
    T = len(ep.steps)

    def title(t: int) -> str:
        return f"{algorithm}  trial {trial}  o_{t} of {T}"

    def cov(rec: dict, when: str) -> str:
        return f"coverage {100 * float(rec[f'coverage_{when}']):.1f} % ({int(rec[f'coverage_{when}_px']):,} px)"

    if not ep.steps:  # ended before any action (the crumple already met C)
        rgb = decode_png(read_rgb_png(path, 0), f"{path} observation 0")
        return [draw_frame(rgb, title(0), "coverage: see results.csv", None, ended)]
    frames = [
        draw_frame(s.observation.rgb, title(t), cov(s.record, "before"), s.action) for t, s in enumerate(ep.steps)
    ]
    last = ep.steps[-1]
    frames.append(draw_frame(last.next_observation.rgb, title(T), cov(last.record, "after"), None, ended))
    return frames


def write_video(path: Path, frames: list[np.ndarray], fps: int = FPS) -> None:
    """The frames (BGR) as an MP4 at `path` (through a temporary file, renamed when complete)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with replacing(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*FOURCC), fps, (w, h))
        if not writer.isOpened():
            raise EvaluationError(f"{path}: OpenCV cannot write an {FOURCC} MP4 here (its VideoWriter does not open)")
        try:
            for f in frames:
                writer.write(f)
        finally:
            writer.release()


def write_videos(out: Path, run: dict, skip: set[str] = frozenset()) -> str:
    """A video of every complete trial of DIR that has none newer than its log (but the logs of
    `skip`, relative to DIR: those that do not read); a summary line."""
    out = Path(out)
    made = kept = 0
    for name in run["policies"]:
        run_dir = out / run["algorithms"][name]["logs"]
        for i in range(int(run["protocol"]["trials"])):
            log = run_dir / EPISODES_DIR / episode_name(i)
            if not log.is_file() or log.relative_to(out).as_posix() in skip:
                continue
            mp4 = video_path(out, name, i)
            if mp4.is_file() and mp4.stat().st_mtime_ns >= log.stat().st_mtime_ns:
                kept += 1
                continue
            write_video(mp4, trial_frames(log, name))
            made += 1
    return f"{made + kept} in {VIDEOS_DIR}/ ({made} made now)"
