"""coverage.png: coverage vs action index per algorithm, mean ± one standard deviation band.

As the paper's coverage-vs-time figure: a trial that stopped early (it reached C, or the
simulation went unstable) keeps its last coverage to the end of the axis; the dashed line is the
threshold. Drawn with matplotlib when it is installed, else with OpenCV (a dependency already).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Colour per curve, RGB (matplotlib's tab10).
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def band(curves: list[list[float]], length: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over trials at action index 0..length, each curve held at its last value."""
    a = np.array([list(c) + [c[-1]] * (length + 1 - len(c)) for c in curves], dtype=np.float64)[:, : length + 1]
    return a.mean(0), a.std(0)


def plot_coverage(path: Path, curves: dict[str, list[list[float]]], threshold: float | None, max_actions: int) -> str:
    """Write the figure; returns how (or why not) it was drawn."""
    curves = {k: v for k, v in curves.items() if v}
    if not curves:
        return "no complete trial to plot"
    length = max(1, min(max_actions, max(len(c) - 1 for v in curves.values() for c in v)))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        _draw_cv2(Path(path), curves, threshold, length)
        return "drawn with OpenCV (matplotlib is not installed)"
    fig, ax = plt.subplots(figsize=(8, 5), dpi=100)
    x = np.arange(length + 1)
    for k, (name, cs) in enumerate(curves.items()):
        m, s = band(cs, length)
        c = np.array(PALETTE[k % len(PALETTE)]) / 255
        ax.plot(x, 100 * m, color=c, label=f"{name} ({len(cs)})")
        ax.fill_between(x, 100 * (m - s), 100 * (m + s), color=c, alpha=0.2)
    if threshold is not None:
        ax.axhline(100 * threshold, ls="--", color="k", lw=1)
        ax.text(length, 100 * threshold + 1, "C", ha="right", va="bottom")
    ax.set(xlabel="action", ylabel="coverage (% of the flat shirt)", xlim=(0, length), ylim=(0, 110))
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return "drawn with matplotlib"


def _draw_cv2(path: Path, curves: dict[str, list[list[float]]], threshold: float | None, length: int) -> None:
    import cv2

    W, H, left, right, top, bottom = 900, 560, 70, 20, 20, 60
    img = np.full((H, W, 3), 255, np.uint8)
    pw, ph = W - left - right, H - top - bottom
    y_max = 110.0

    def px(x, y):
        return np.stack([left + np.asarray(x) / length * pw, top + ph - np.clip(np.asarray(y), 0, y_max) / y_max * ph], -1).round().astype(np.int32)

    font, grey, black = cv2.FONT_HERSHEY_SIMPLEX, (200, 200, 200), (0, 0, 0)
    for y in range(0, 101, 20):
        (x0, y0), (x1, _) = px([0, length], [y, y])
        cv2.line(img, (x0, y0), (x1, y0), grey, 1)
        cv2.putText(img, f"{y}", (left - 38, y0 + 5), font, 0.45, black, 1, cv2.LINE_AA)
    step = max(1, int(np.ceil(length / 10)))
    for x in range(0, length + 1, step):
        (xx, yy) = px([x], [0])[0]
        cv2.line(img, (xx, yy), (xx, yy + 5), black, 1)
        cv2.putText(img, f"{x}", (xx - 8, yy + 22), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), black, 1)
    cv2.putText(img, "action", (left + pw // 2 - 25, H - 12), font, 0.55, black, 1, cv2.LINE_AA)
    cv2.putText(img, "coverage %", (5, top + 12), font, 0.45, black, 1, cv2.LINE_AA)
    x = np.arange(length + 1)
    for k, (name, cs) in enumerate(curves.items()):
        colour = PALETTE[k % len(PALETTE)][::-1]  # BGR
        m, s = band(cs, length)
        poly = np.concatenate([px(x, 100 * (m + s)), px(x, 100 * (m - s))[::-1]])
        layer = img.copy()
        cv2.fillPoly(layer, [poly], colour)
        img = cv2.addWeighted(layer, 0.2, img, 0.8, 0)
    for k, (name, cs) in enumerate(curves.items()):
        colour = PALETTE[k % len(PALETTE)][::-1]
        m, _ = band(cs, length)
        cv2.polylines(img, [px(x, 100 * m)], False, colour, 2, cv2.LINE_AA)
        ly = top + ph - 20 - 22 * (len(curves) - 1 - k)
        cv2.line(img, (left + pw - 170, ly), (left + pw - 140, ly), colour, 2, cv2.LINE_AA)
        cv2.putText(img, f"{name} ({len(cs)})", (left + pw - 132, ly + 5), font, 0.5, black, 1, cv2.LINE_AA)
    if threshold is not None:
        (x0, y0), (x1, _) = px([0, length], [100 * threshold] * 2)
        for xs in range(x0, x1, 12):
            cv2.line(img, (xs, y0), (min(xs + 6, x1), y0), black, 1)
        cv2.putText(img, "C", (x1 - 16, y0 - 6), font, 0.5, black, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)
