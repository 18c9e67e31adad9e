"""PNG plots of runs (matplotlib, headless): trajectories with obstacles and shape, and metric time series."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from planner.obstacles import Obstacles

Array = npt.NDArray[np.float64]
METHOD_COLOURS = {"grf": "tab:blue", "olfati-saber": "tab:orange", "vasarhelyi": "tab:green"}


def save(fig: Figure, path: Path) -> None:
    """Lay the figure out tightly, write it and close it.

    tight_layout leaves a placeholder layout engine on the figure, which makes savefig draw it twice (a dry run for
    the engine, then the image); it has nothing left to do, so it goes before the one draw."""
    fig.tight_layout()
    fig.set_layout_engine(None)
    fig.savefig(path)
    plt.close(fig)


def draw_obstacles(ax: plt.Axes, obstacles: Obstacles) -> None:
    for (x, y), r in zip(obstacles.centres, obstacles.radii, strict=True):
        ax.add_patch(Circle((x, y), r, color="0.35", alpha=0.8, lw=0))
    n_c = len(obstacles.radii)
    for j, closed in enumerate(obstacles.closed):
        segs = obstacles.segments[obstacles.owner == n_c + j]
        if closed:
            ax.add_patch(Polygon(segs[:, 0], closed=True, color="0.35", alpha=0.8, lw=0))
        else:
            ax.plot(*np.vstack([segs[:, 0], segs[-1:, 1]]).T, color="0.2", lw=3)


def plot_trajectories(
    path: Path,
    p: Array,
    obstacles: Obstacles,
    regions: Sequence[tuple[str, Array]] = (),
    route: Array | None = None,
    title: str = "",
) -> None:
    """p (T, N, 2) paths; regions as (label, cells (n, 2) world) drawn faintly; route (W, 2) dashed."""
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    cmap = plt.get_cmap("tab20")
    for label, cells in regions:
        ax.scatter(cells[:, 0], cells[:, 1], s=1, color="tab:purple", alpha=0.08, lw=0, rasterized=True)
        x, y = cells.mean(axis=0)
        ax.text(x, y, label, color="tab:purple", alpha=0.5, ha="center", va="center")
    draw_obstacles(ax, obstacles)
    if route is not None:
        ax.plot(route[:, 0], route[:, 1], "--", color="0.5", lw=1, label="route")
    n = p.shape[1]
    lw = 0.8 if n <= 60 else 0.3
    for i in range(n):
        ax.plot(p[:, i, 0], p[:, i, 1], color=cmap(i % 20), lw=lw, alpha=0.9)
    ax.scatter(p[0, :, 0], p[0, :, 1], s=8, marker="o", facecolors="none", edgecolors="k", lw=0.5, label="start")
    ax.scatter(p[-1, :, 0], p[-1, :, 1], s=10, marker="o", color="k", label="end")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    save(fig, path)


def plot_series(
    path: Path,
    t: Array,
    series: Mapping[str, Array],
    ylabel: str,
    title: str = "",
    band: tuple[Array, Array] | None = None,
    hline: float | None = None,
) -> None:
    """One figure of named time series (each (T,)); `band` shades a (low, high) envelope."""
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    if band is not None:
        ax.fill_between(t, band[0], band[1], color="tab:blue", alpha=0.2, lw=0)
    for name, y in series.items():
        ax.plot(t, y, lw=1.2, label=name, color=METHOD_COLOURS.get(name))
    if hline is not None:
        ax.axhline(hline, color="tab:red", lw=0.8, ls=":")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(series) > 1 or band is not None:
        ax.legend(loc="best", fontsize=8)
    save(fig, path)


def plot_bands(path: Path, t: Array, runs: Mapping[str, tuple[Array, Array]], ylabel: str, title: str = "") -> None:
    """Overlaid mean ± std bands per method: runs maps name -> (mean (T,), std (T,))."""
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    for name, (mean, std) in runs.items():
        colour = METHOD_COLOURS.get(name)
        ax.plot(t, mean, lw=1.2, label=name, color=colour)
        ax.fill_between(t, mean - std, mean + std, alpha=0.2, color=colour, lw=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, path)


def plot_phase_snapshots(path: Path, snapshots: Sequence[tuple[str, Array, Array, Array]], title: str = "") -> None:
    """One panel per shape phase: (label, cells (n, 2) world, trail (T, N, 2) of its last seconds, heading (N, 2))."""
    cols = min(4, len(snapshots))
    rows = int(np.ceil(len(snapshots) / cols))
    panel = 3.2 if cols >= 3 else 5.0
    fig, axes = plt.subplots(rows, cols, figsize=(panel * cols, (panel + 0.2) * rows), dpi=110, squeeze=False)
    for ax, (label, cells, trail, heading) in zip(axes.flat, snapshots, strict=False):
        ax.scatter(cells[:, 0], cells[:, 1], s=1.5, color="tab:purple", alpha=0.3, lw=0, rasterized=True)
        for i in range(trail.shape[1]):
            ax.plot(trail[:, i, 0], trail[:, i, 1], color="0.6", lw=0.6)
        end = trail[-1]
        ax.scatter(end[:, 0], end[:, 1], s=14, color="k", zorder=3)
        ax.quiver(end[:, 0], end[:, 1], heading[:, 0], heading[:, 1], color="tab:red", scale=8, width=0.006, zorder=4)
        ax.set_title(label)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(snapshots) :]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    save(fig, path)
