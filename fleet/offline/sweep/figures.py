"""The report's figures (matplotlib, headless): each metric against each axis, heatmaps of pairs of axes, the
Pareto fronts, and the sampled series over time."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from fleet.offline.sweep.study import Study, objective_points, pareto
from fleet.offline.sweep.task import SERIES
from viz.plots import plot_bands, plt, save

HEAT = ("entering_rate_final", "coverage_rate_final", "d_min", "rms_jerk")  # the metrics of heatmaps and overview
MAX_SERIES_SETTINGS = 10  # more lines than this in one plot are not read


def draw_all(out: Path, st: Study) -> list[str]:
    """Every figure the study has data for (those of an earlier report removed); their file names."""
    for old in out.glob("*.png"):
        old.unlink()
    names = [n for n in (overview(out, st),) if n] + [against(out, st, axis) for axis in st.axes]
    names += [n for a, b in itertools.combinations(list(st.axes)[:5], 2) if (n := heatmap(out, st, a, b))]
    names += [n for n in (pareto_fronts(out, st), *(series(out, st, key) for key in SERIES)) if n]
    return names


def _positions(values: list[Any]) -> tuple[list[float], list[str] | None]:
    """x positions of an axis's values: the numbers themselves, or 0, 1, … with labels for text (and None)."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    return list(range(len(values))), [str(v) for v in values]


def _grid(count: int, cols: int = 4) -> tuple[Any, list[Any]]:
    cols = min(cols, count)
    rows = math.ceil(count / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.6 * rows), dpi=100, squeeze=False)
    for ax in axs.flat[count:]:
        ax.set_visible(False)
    return fig, list(axs.flat)


def against(out: Path, st: Study, axis: str) -> str:
    """param_<axis>.png: a panel per metric, mean ± std over seeds (the other axes at their reference), or every
    run as a dot where no two settings differ in this axis alone (a random sample)."""
    settings = st.along(axis)
    fig, panels = _grid(len(st.metrics))
    values = st.axes[axis]
    x_of = dict(zip(map(repr, values), _positions(values)[0], strict=True))
    for ax, metric in zip(panels, st.metrics, strict=False):
        if len(settings) >= 2:
            x = [x_of[repr(s.rows[0].get(axis))] for s in settings]
            ax.errorbar(
                x, [s.mean(metric) for s in settings], [s.std(metric) for s in settings], marker="o", ms=3, capsize=3
            )
        else:
            pts = [(x_of[repr(r.get(axis))], r.get(metric)) for r in st.rows if isinstance(r.get(metric), (int, float))]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ".", ms=3, alpha=0.6)
        _x_axis(ax, axis, _positions(values)[0], _positions(values)[1])
        ax.set_title(metric, fontsize=9)
    fig.suptitle(f"against {axis} (mean ± std over seeds; other axes at their reference)", fontsize=10)
    name = f"param_{axis}.png"
    save(fig, out / name)
    return name


def overview(out: Path, st: Study) -> str | None:
    """overview.png: a row per axis, a column per HEAT metric, mean ± std over seeds (the other axes at their
    reference): the study at a glance."""
    metrics = [m for m in HEAT if m in st.metrics]
    axes = [a for a in st.axes if len(st.along(a)) >= 2]
    if not metrics or not axes:
        return None
    fig, grid = plt.subplots(
        len(axes), len(metrics), figsize=(3.2 * len(metrics), 2.4 * len(axes)), dpi=100, squeeze=False
    )
    for row, axis in zip(grid, axes, strict=True):
        settings = st.along(axis)
        x, labels = _positions([s.rows[0].get(axis) for s in settings])
        for ax, metric in zip(row, metrics, strict=True):
            ax.errorbar(
                x, [s.mean(metric) for s in settings], [s.std(metric) for s in settings], marker="o", ms=3, capsize=3
            )
            _x_axis(ax, axis, x, labels)
            ax.set_ylabel(metric, fontsize=8)
    fig.suptitle("mean ± std over seeds, the other axes at their reference", fontsize=10)
    save(fig, out / "overview.png")
    return "overview.png"


def _x_axis(ax: Any, axis: str, x: list[float], labels: list[str] | None) -> None:
    """Label the x axis; text values by name, numbers spanning 20× or more on a log scale."""
    if labels is not None:
        ax.set_xticks(range(len(labels)), labels, rotation=30, fontsize=7)
    elif min(x) > 0 and max(x) >= 20 * min(x):
        ax.set_xscale("log")
    ax.set_xlabel(axis, fontsize=8)
    ax.grid(alpha=0.3)


def heatmap(out: Path, st: Study, a: str, b: str) -> str | None:
    """heatmap_<a>_<b>.png of the HEAT metrics' means, when at least a 2 × 2 block of the pair was run."""
    settings = st.along(a, b)
    va, vb = st.axes[a], st.axes[b]
    ia, ib = {repr(v): i for i, v in enumerate(va)}, {repr(v): i for i, v in enumerate(vb)}
    cells = {(ia[repr(s.rows[0].get(a))], ib[repr(s.rows[0].get(b))]): s for s in settings}
    ref = (ia[repr(st.reference(a))], ib[repr(st.reference(b))])
    if not any(i != ref[0] and j != ref[1] for i, j in cells):  # a cross through the reference is no map
        return None
    metrics = [m for m in HEAT if m in st.metrics]
    if not metrics:
        return None
    fig, panels = _grid(len(metrics))
    for ax, metric in zip(panels, metrics, strict=False):
        grid = np.full((len(vb), len(va)), np.nan)
        for (i, j), s in cells.items():
            grid[j, i] = s.mean(metric)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.8)
        ax.set_xticks(range(len(va)), [f"{v:.3g}" if isinstance(v, float) else str(v) for v in va], fontsize=7)
        ax.set_yticks(range(len(vb)), [f"{v:.3g}" if isinstance(v, float) else str(v) for v in vb], fontsize=7)
        ax.set_xlabel(a, fontsize=8)
        ax.set_ylabel(b, fontsize=8)
        ax.set_title(metric, fontsize=9)
    name = f"heatmap_{a}_{b}.png"
    save(fig, out / name)
    return name


def pareto_fronts(out: Path, st: Study) -> str | None:
    """pareto.png: each setting's mean entering / coverage against d_min / RMS jerk, the pair's front in red."""
    points = objective_points(st.settings)
    if not len(points) or np.isnan(points[:, :2]).all():
        return None
    fig, panels = _grid(4, cols=2)
    for ax, (i, j) in zip(panels, itertools.product((0, 1), (2, 3)), strict=True):
        xy = points[:, [j, i]]  # both maximised: d_min and −jerk
        front = pareto(xy)
        x = xy[:, 0] if j == 2 else -xy[:, 0]  # jerk drawn as itself
        ax.plot(x, xy[:, 1], "o", ms=4, color="0.6")
        ordered = np.argsort(x[front])
        ax.plot(x[front][ordered], xy[front, 1][ordered], "o-", ms=5, color="tab:red")
        ax.set_xlabel(("d_min [m]", "RMS jerk [m/s³]")[j - 2], fontsize=8)
        ax.set_ylabel(("entering rate", "coverage rate")[i], fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Pareto fronts of {len(points)} settings (means over seeds)", fontsize=10)
    save(fig, out / "pareto.png")
    return "pareto.png"


def series(out: Path, st: Study, key: str) -> str | None:
    """series_<key>.png: the key's mean ± std over seeds against time, one band a setting (at most 10 settings)."""
    column = f"{key}_series"
    if len(st.settings) > MAX_SERIES_SETTINGS or not any(r.get(column) for r in st.rows):
        return None
    dt = float(st.rows[0].get("series_dt_s") or 1.0)
    length = max(len(r.get(column) or []) for r in st.rows)
    bands = {}
    for s in st.settings:
        stack = np.full((len(s.rows), length), np.nan)
        for k, r in enumerate(s.rows):
            vals = r.get(column) or []
            stack[k, : len(vals)] = vals
        bands[st.label(s)] = _band(stack)
    name = f"series_{key}.png"
    t = dt * np.arange(1, length + 1, dtype=np.float64)
    plot_bands(out / name, t, bands, key.replace("_", " "), "mean ± std over seeds")
    return name


def _band(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(all="ignore"):
        counted = np.isfinite(stack).sum(axis=0)
        mean = np.where(counted > 0, np.nansum(stack, axis=0) / np.maximum(counted, 1), np.nan)
        std = np.sqrt(np.where(counted > 0, np.nansum((stack - mean) ** 2, axis=0) / np.maximum(counted, 1), np.nan))
    return mean, std
