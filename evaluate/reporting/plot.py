"""coverage_vs_time.png / .svg: the paper's coverage figure, drawn with matplotlib.

Two panels sharing the coverage axis (% of the flat shirt): coverage against the action index, and
coverage against the simulated cell's clock (seconds, the sum of the actions' `sim_seconds`, as the
paper plots its real robot's time). Per algorithm, one colour: the mean over its trials, shaded
± one standard deviation; the threshold C dashed. A trial that stopped early (it reached C, or the
simulation went unstable) keeps its last coverage to the end of either axis; against time, a
trial's coverage is that of its last completed action.

The files are a function of the curves alone (no date in the SVG, fixed SVG ids, PNG metadata of
the matplotlib version only), so a run and `report` of it write the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from collect.recording.files import replacing

FIGURE = "coverage_vs_time"  # DIR/coverage_vs_time.png and DIR/coverage_vs_time.svg
TIME_POINTS = 201  # the time axis's sample points


def band(curves: list[list[float]], length: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over trials at action index 0..length, each curve held at its last value."""
    a = np.array([list(c) + [c[-1]] * (length + 1 - len(c)) for c in curves], dtype=np.float64)[:, : length + 1]
    return a.mean(0), a.std(0)


def time_band(curves: list[list[float]], times: list[list[float]], grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over trials at the times of `grid`: each trial's coverage after its last
    action completed by then (times[k]: the clock when o_k was observed, times[0] = 0)."""
    a = np.array(
        [
            np.asarray(c, np.float64)[np.searchsorted(np.asarray(t, np.float64), grid, side="right") - 1]
            for c, t in zip(curves, times)
        ]
    )
    return a.mean(0), a.std(0)


def colours(n: int) -> list:
    import matplotlib  # at call time: keeps matplotlib out of start-up

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(k % cmap.N) for k in range(n)]


def plot_coverage(
    out: Path,
    curves: dict[str, list[list[float]]],
    times: dict[str, list[list[float]]],
    threshold: float | None,
    max_actions: int,
) -> list[str]:
    """Write DIR/coverage_vs_time.png and .svg; returns their names (none without a complete trial)."""
    import matplotlib  # at call time: keeps matplotlib out of start-up

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # at call time: keeps matplotlib out of start-up
    from matplotlib.ticker import MaxNLocator  # at call time: keeps matplotlib out of start-up

    names = [k for k, v in curves.items() if v]
    if not names:
        return []
    length = max(1, min(max_actions, max(len(c) - 1 for k in names for c in curves[k])))
    t_end = max([t[-1] for k in names for t in times[k]] + [0.0]) or 1.0
    grid = np.linspace(0.0, t_end, TIME_POINTS)
    with plt.rc_context({"svg.hashsalt": "foldcell", "svg.fonttype": "path", "font.size": 10}):
        fig, (ax_a, ax_t) = plt.subplots(1, 2, figsize=(12, 4.6), dpi=100, sharey=True)
        x = np.arange(length + 1)
        for name, c in zip(names, colours(len(names))):
            m, s = band(curves[name], length)
            ax_a.plot(x, 100 * m, color=c, lw=1.8, label=f"{name} ({len(curves[name])} trials)")
            ax_a.fill_between(x, 100 * (m - s), 100 * (m + s), color=c, alpha=0.2, lw=0)
            m, s = time_band(curves[name], times[name], grid)
            ax_t.plot(grid, 100 * m, color=c, lw=1.8)
            ax_t.fill_between(grid, 100 * (m - s), 100 * (m + s), color=c, alpha=0.2, lw=0)
        for ax, right in ((ax_a, length), (ax_t, t_end)):
            if threshold is not None:
                ax.axhline(100 * threshold, ls="--", color="k", lw=1)
                ax.text(right, 100 * threshold + 1, "C", ha="right", va="bottom")
            ax.grid(alpha=0.3)
        ax_a.set(
            xlabel="actions",
            ylabel="coverage (% of the flat shirt)",
            xlim=(0, length),
            ylim=(0, 110),
            title="coverage vs actions",
        )
        ax_t.set(xlabel="time (s, the simulated cell's clock)", xlim=(0, t_end), title="coverage vs time")
        ax_a.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax_a.legend(loc="lower right", fontsize=9)
        fig.tight_layout()
        written = []
        for ext, meta in (("png", {"Software": f"matplotlib {matplotlib.__version__}"}), ("svg", {"Date": None})):
            path = Path(out) / f"{FIGURE}.{ext}"
            with replacing(path) as tmp:
                fig.savefig(tmp, format=ext, metadata=meta)
            written.append(path.name)
        plt.close(fig)
    return written
