"""Regions of interest for shape formation: a bitmap of square cells in the shape's own frame, and its pose.

A `Shape` lives in its local frame: origin at the centroid of its cells, x along the shape's heading (a text
reads along +x), y to its left (the text's up), metres. Bitmap row 0 is the top (largest y), so cell (r, c) has
its centre at ((c − c0)·l, (r0 − r)·l) with (r0, c0) the mean row and column of the cells and l the cell size.
A `RegionView` places a shape in the world at a centre, heading and velocity (the paper's "initial position and
speed sequence of the region", read from a trajectory at time t).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont
from scipy.spatial import cKDTree

from planner.energies import raised_cosine
from planner.errors import InputError

if TYPE_CHECKING:
    from planner.trajectory import Trajectory

Array = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

_DEFAULT_RES = 100  # cells across the largest extent when neither `cells` nor `cell_size` is given
_MAX_RES = 2000  # cells across at most (a typo in cell_size would otherwise render a bitmap of terabytes)
_OVERSAMPLE = 4  # rendered pixels per cell (at least) before box-filtering down to the grid
_MAX_RENDER_PX = 8192
_MAX_TABLE_BYTES = 512 * 2**20


@dataclass(frozen=True, eq=False, repr=False)
class Shape:
    """A region as a bitmap: mask (H, W) bool of cells (row 0 on top), cell_size l [m]; local frame (module doc)."""

    mask: Mask
    cell_size: float

    def __post_init__(self) -> None:
        mask = np.array(self.mask, dtype=bool)
        if mask.ndim != 2 or not mask.any():
            raise InputError(f"shape mask must be a 2-D bitmap with at least one cell, got shape {mask.shape}")
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise InputError(f"shape cell_size must be a positive number of metres, got {self.cell_size!r}")
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "cell_size", float(self.cell_size))

    def __repr__(self) -> str:
        return f"Shape({self.n} cells of {self.cell_size * 100:.2f} cm, {self.size:.2f} m across)"

    @cached_property
    def origin(self) -> tuple[float, float]:
        """(r0, c0): the centroid of the cells in (row, column) index units — the local origin."""
        rows, cols = np.nonzero(self.mask)
        return float(rows.mean()), float(cols.mean())

    @cached_property
    def cells(self) -> Array:
        """(n, 2) local cell centres [m]."""
        rows, cols = np.nonzero(self.mask)
        r0, c0 = self.origin
        out = np.stack([(cols - c0) * self.cell_size, (r0 - rows) * self.cell_size], axis=1)
        out.setflags(write=False)
        return out

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree over `cells` (local frame), built once."""
        return cKDTree(self.cells)

    @property
    def n(self) -> int:
        """Number of cells."""
        return int(np.count_nonzero(self.mask))

    @property
    def size(self) -> float:
        """Largest extent of the bitmap [m]."""
        extent: int = max(self.mask.shape)
        return extent * self.cell_size

    @property
    def area(self) -> float:
        """Total cell area n·l² [m²]."""
        return self.n * self.cell_size**2

    def index(self, local: Array) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(row, column) of the cell containing each local point (..., 2); may fall outside the bitmap."""
        local = np.asarray(local, dtype=float)
        r0, c0 = self.origin
        big = 4.0 * 2**40  # keeps far (or non-finite) points far, without integer overflow
        # fmax/fmin ignore NaN: NaN -> −big, ±inf -> ±big (nan_to_num + clip in two passes each)
        col = np.fmin(np.fmax(local[..., 0] / self.cell_size + c0, -big), big)
        row = np.fmin(np.fmax(r0 - local[..., 1] / self.cell_size, -big), big)
        return np.rint(row).astype(np.int64), np.rint(col).astype(np.int64)

    def contains(self, local: Array) -> npt.NDArray[np.bool_]:
        """Whether each local point (..., 2) lies in a cell of the shape (bitmap lookup)."""
        return self._has(*self.index(local))

    def _has(self, row: npt.NDArray[np.int64], col: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        """Whether cell (row, col) is one of the shape's (False outside the bitmap)."""
        h, w = self.mask.shape
        ok = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        out = np.zeros(row.shape, dtype=bool)
        out[ok] = self.mask[row[ok], col[ok]]
        return out

    def sized_for(self, robots: int, spacing: float) -> Shape:
        """A copy rescaled so its area equals `robots` discs of diameter `spacing` [m] (Sun 2023's cell-size rule)."""
        if int(robots) != robots or robots < 1:
            raise InputError(f"sized_for robots must be a positive integer, got {robots!r}")
        if not (math.isfinite(spacing) and spacing > 0):
            raise InputError(f"sized_for spacing must be a positive number of metres, got {spacing!r}")
        target = robots * math.pi * (spacing / 2.0) ** 2
        return Shape(self.mask, self.cell_size * math.sqrt(target / self.area))

    @classmethod
    def from_text(
        cls,
        text: str,
        size: float,
        *,
        cells: int | None = None,
        cell_size: float | None = None,
        font: str | None = None,
    ) -> Shape:
        """Text rendered with Pillow (its scalable default font, or the TrueType/OpenType file `font`), cropped to ink.

        size [m] is the largest extent; the grid has `cells` cells (±~1 %), or cells of `cell_size` [m], or 100
        cells across the largest extent when neither is given.
        """
        if not isinstance(text, str) or not text:
            raise InputError(f"shape text must be a non-empty string, got {text!r}")
        if font is not None and not Path(font).is_file():
            raise InputError(f"shape font {font!r} is not a readable font file")

        def render(px: int) -> Mask:
            try:
                face = ImageFont.load_default(size=px) if font is None else ImageFont.truetype(font, px)
            except OSError as exc:
                raise InputError(f"shape font {font!r} cannot be loaded: {exc}") from exc
            left, top, right, bottom = ImageDraw.Draw(Image.new("L", (1, 1))).textbbox((0, 0), text, font=face)
            margin = px // 8 + 2
            img = Image.new("L", (int(right - left + 2 * margin), int(bottom - top + 2 * margin)), 0)
            ImageDraw.Draw(img).text((margin - left, margin - top), text, fill=255, font=face)
            return np.asarray(img) >= 128

        return _rendered(render, size, cells, cell_size, f"shape text {text!r}")

    @classmethod
    def from_image(
        cls,
        path: str | Path,
        size: float,
        *,
        cells: int | None = None,
        cell_size: float | None = None,
        threshold: float = 0.5,
    ) -> Shape:
        """Dark pixels (luminance < threshold, transparent pixels count as white) of an image file, cropped to them."""
        if not (0.0 < threshold <= 1.0):
            raise InputError(f"shape image threshold must be in (0, 1], got {threshold!r}")
        try:
            with Image.open(path) as img:
                img.load()
                rgba = img.convert("RGBA")
        except (OSError, ValueError, Image.DecompressionBombError) as exc:
            raise InputError(f"shape image {str(path)!r} cannot be read as an image: {exc}") from exc
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        gray = np.asarray(Image.alpha_composite(white, rgba).convert("L"), dtype=float) / 255.0
        return _fit(gray < threshold, size, cells, cell_size, f"shape image {str(path)!r}")

    @classmethod
    def butterfly(cls, size: float = 4.4, cells: int | None = 9752) -> Shape:
        """The paper's Sim 2 region: the filled outline of Fay's butterfly curve, upright (head +y), `size` m across.

        The curve r(t) = e^{cos t} − 2 cos 4t − sin⁵(t/12), point r·(sin t, cos t), t ∈ [0, 24π], loops over itself;
        the region is its star-shaped envelope: in each direction φ the largest radius the curve reaches there.
        """
        phi = np.linspace(0.0, 2.0 * np.pi, 2048, endpoint=False)
        t = phi[:, None] + 2.0 * np.pi * np.arange(12)[None, :]

        def r(t: Array) -> Array:
            radius: Array = np.exp(np.cos(t)) - 2.0 * np.cos(4.0 * t) - np.sin(t / 12.0) ** 5
            return radius

        rho = np.maximum(np.maximum(r(t), -r(t + np.pi)).max(axis=1), 0.0)
        xy = rho[:, None] * np.stack([np.sin(phi), np.cos(phi)], axis=1)
        lo, span = xy.min(axis=0), float((xy.max(axis=0) - xy.min(axis=0)).max())

        def render(px: int) -> Mask:
            q = (xy - lo) / span * (px - 1)
            img = Image.new("L", (px, px), 0)
            ImageDraw.Draw(img).polygon([(float(a), float(px - 1 - b)) for a, b in q], fill=255)
            return np.asarray(img) >= 128

        return _rendered(render, size, cells, None, "butterfly")


def _resolution(ink: Mask, size: float, cells: int | None, cell_size: float | None, what: str) -> int:
    """Grid cells across the largest extent of `ink` for the requested cell count or cell size."""
    if not (isinstance(size, (int, float)) and math.isfinite(size) and size > 0):
        raise InputError(f"{what}: size must be a positive number of metres, got {size!r}")
    if cells is not None and cell_size is not None:
        raise InputError(f"{what}: give cells or cell_size, not both")
    if cell_size is not None:
        if not (math.isfinite(cell_size) and 0 < cell_size <= size):
            raise InputError(f"{what}: cell_size must be in (0, size], got {cell_size!r}")
        res = max(1, round(size / cell_size))
    elif cells is not None:
        if int(cells) != cells or cells < 1:
            raise InputError(f"{what}: cells must be a positive integer, got {cells!r}")
        fill = np.count_nonzero(ink) / max(ink.shape) ** 2
        res = max(1, round(math.sqrt(cells / fill)))
    else:
        res = _DEFAULT_RES
    if res > _MAX_RES:
        asked = f"cell_size {cell_size!r}" if cell_size is not None else f"{cells!r} cells"
        raise InputError(f"{what}: {res} cells across {size:g} m ({asked}), more than {_MAX_RES}")
    return res


def _rendered(
    render: Callable[[int], Mask], size: float, cells: int | None, cell_size: float | None, what: str
) -> Shape:
    """Render at a trial scale, re-render finely enough for the grid (≥ _OVERSAMPLE px per cell), then fit."""
    px = 256
    ink = _crop(render(px))
    if not ink.any():
        raise InputError(f"{what} renders to nothing (no ink)")
    need = _OVERSAMPLE * _resolution(ink, size, cells, cell_size, what)
    if max(ink.shape) < need:
        ink = _crop(render(min(_MAX_RENDER_PX, math.ceil(px * need / max(ink.shape)))))
    return _fit(ink, size, cells, cell_size, what)


def _crop(mask: Mask) -> Mask:
    """The bounding box of the True pixels (an empty array when there are none)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return mask[:0, :0]
    return mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]


def _fit(ink: Mask, size: float, cells: int | None, cell_size: float | None, what: str) -> Shape:
    """Box-filter a fine ink bitmap down to the grid and binarise it, so the count matches `cells` (±~1 %).

    The grid has `res` cells across the largest extent; a cell is inside when its ink coverage reaches 0.5, or —
    to land on `cells` — the coverage of the cells-th most covered cell, kept within [0.25, 0.75] (a sub-cell
    shift of the outline); `res` is re-estimated from the count until it is within 0.5 % (≤ 5 tries, the best
    kept). The cell size is then size / (largest extent in cells), or `cell_size` if given.
    """
    ink = _crop(ink)
    if not ink.any():
        raise InputError(f"{what} has no dark pixels")
    res = _resolution(ink, size, cells, cell_size, what)
    mask = best = _binarise(ink, res, cells)
    for _ in range(5):  # cells ∝ res²: re-estimate res from the count, keep the best
        count = int(np.count_nonzero(mask))
        if cells is None or abs(count / cells - 1.0) <= 0.005:
            break
        step = round(res * math.sqrt(cells / max(1, count))) - res
        res += step if step else (1 if count < cells else -1)
        if res < 1:
            break
        mask = _binarise(ink, res, cells)
        if abs(np.count_nonzero(mask) - cells) < abs(np.count_nonzero(best) - cells):
            best = mask
    mask = best
    if not mask.any():
        raise InputError(f"{what} leaves no cell at {res} cells across; ask for more cells or smaller cells")
    return Shape(mask, cell_size if cell_size is not None else size / max(mask.shape))


def _binarise(ink: Mask, res: int, cells: int | None) -> Mask:
    """The ink's coverage on a grid `res` cells across, thresholded as `_fit` says and cropped."""
    scale = res / max(ink.shape)
    grid = (max(1, round(ink.shape[1] * scale)), max(1, round(ink.shape[0] * scale)))
    coverage = (
        np.asarray(Image.fromarray(ink.astype(np.uint8) * 255).resize(grid, Image.Resampling.BOX), dtype=float) / 255.0
    )
    threshold = 0.5
    if cells is not None:
        ranked = np.sort(coverage, axis=None)[::-1]
        threshold = float(np.clip(ranked[min(int(cells), ranked.size) - 1], 0.25, 0.75))
    return _crop(coverage >= threshold - 1e-9)


@dataclass(frozen=True, eq=False)
class RegionView:
    """A shape placed in the world: centre (2,) [m], heading [rad] of the local x axis, velocity (2,) [m/s]."""

    shape: Shape
    centre: Array = field(default_factory=lambda: np.zeros(2))
    heading: float = 0.0
    velocity: Array = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        for name in ("centre", "velocity"):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (2,) or not (math.isfinite(value[0]) and math.isfinite(value[1])):
                raise InputError(f"RegionView.{name} must be a finite (2,) vector, got {getattr(self, name)!r}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not math.isfinite(self.heading):
            raise InputError(f"RegionView.heading must be finite, got {self.heading!r}")
        object.__setattr__(self, "heading", float(self.heading))

    def to_local(self, points: Array) -> Array:
        """World points (..., 2) -> the shape's local frame (..., 2)."""
        d = np.asarray(points, dtype=float) - self.centre
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.stack([c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]], axis=-1)

    def to_world(self, local: Array) -> Array:
        """Local points (..., 2) -> world (..., 2)."""
        q = np.asarray(local, dtype=float)
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.stack([c * q[..., 0] - s * q[..., 1], s * q[..., 0] + c * q[..., 1]], axis=-1) + self.centre

    def cells_world(self) -> Array:
        """(n, 2) world cell centres."""
        return self.to_world(self.shape.cells)

    def inside(self, points: Array) -> npt.NDArray[np.bool_]:
        """(P,) whether each world point (P, 2) lies in a region cell (bitmap lookup, O(P))."""
        return self.shape._has(*self._cell(_points(points, "points")))

    def _cell(self, points: Array) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """shape.index(to_local(points)) for world points (N, 2) as one affine map: (row, col) each (N,)."""
        c, s, cell = math.cos(self.heading), math.sin(self.heading), self.shape.cell_size
        grid = (points - self.centre) @ np.array([[s / cell, c / cell], [-c / cell, s / cell]])
        grid += self.shape.origin
        big = 4.0 * 2**40  # as in Shape.index: far (or NaN) points stay far, without integer overflow
        np.fmin(np.fmax(grid, -big, out=grid), big, out=grid)
        cells = np.rint(grid, out=grid).astype(np.int64)
        return cells[:, 0], cells[:, 1]

    def nearest_cell(self, points: Array) -> Array:
        """(P, 2) world centre of the region cell nearest to each world point (P, 2) (KD-tree, O(P log n))."""
        _, idx = self.shape.tree.query(self.to_local(_points(points, "points")))
        return self.to_world(self.shape.cells[idx])

    def nearest_free_cell(
        self, points: Array, others: Array, others_valid: npt.NDArray[np.bool_], r_occ: float
    ) -> Array:
        """(P, 2) world centre of the region cell nearest to each point that no valid other (P, K, 2) occupies
        (lies within r_occ of), among the FREE_SEARCH shape cells nearest to the cell that is nearest to the
        point's grid cell (the shape's distance transform and cell rings, `_Nearest`): O(FREE_SEARCH) a point.
        When all of those are occupied (the ring spans a few cells, r_occ many), the nearest free cell of the whole
        shape, O(n·K); the nearest ring cell when no cell of the shape is free."""
        pts = _points(points, "points")
        row, col = self._cell(pts)
        return self._nearest_free(
            pts, row, col, np.asarray(others, dtype=float), np.asarray(others_valid, dtype=bool), float(r_occ)
        )

    def _nearest_free(
        self,
        pts: Array,
        row: npt.NDArray[np.int64],
        col: npt.NDArray[np.int64],
        others: Array,
        valid: npt.NDArray[np.bool_],
        r_occ: float,
    ) -> Array:
        """nearest_free_cell for points pts (P, 2) in grid cells (row, col) (P,), others (P, K, 2), valid (P, K)."""
        tab = _nearest_tables(self.shape)
        h, w = tab.near.shape
        first = tab.near[np.clip(row + tab.pad, 0, h - 1), np.clip(col + tab.pad, 0, w - 1)]
        cells = self.to_world(self.shape.cells[tab.ring[first]])  # (P, O, 2)
        rel = cells - pts[:, None, :]
        d2 = rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
        gap = np.linalg.norm(cells[:, :, None, :] - others[:, None, :, :], axis=-1)
        blocked = np.any((gap < r_occ) & valid[:, None, :], axis=-1)
        free_d2 = np.where(blocked, np.inf, d2)
        pick = np.argmin(free_d2, axis=1)
        rows = np.arange(len(pts))
        none = np.isinf(free_d2[rows, pick])
        pick[none] = np.argmin(d2[none], axis=1)
        nearest: Array = cells[rows, pick]
        if none.any():
            every = self.cells_world()
            for i in np.flatnonzero(none):  # one point at a time: (n, K) distances, not (P, n, K)
                nearest[i] = _free_nearest(every, pts[i], others[i][valid[i]], r_occ, nearest[i])
        return nearest

    def mean_shift_target(
        self, points: Array, others: Array, others_valid: npt.NDArray[np.bool_], r_sen: float, r_occ: float
    ) -> Array:
        """p_ms of eq. msVs for each robot: the f(‖p_i − p_j‖/r_sen)-weighted mean of the free region cells within
        r_sen.

        points (P, 2) world robot positions; others (P, K, 2) world positions of the robots each one perceives,
        others_valid (P, K) marks the real ones. A cell is occupied for robot i when it lies within r_occ [m] of one
        of its valid others (the paper takes r_occ = r_a). Returns (P, 2) world targets; p_i itself where no free
        cell is in range. Evaluated on the grid: p_i and its others are snapped to their cells' centres (an error
        of at most l/√2 in each distance), so one precomputed stencil of bit-packed cell offsets serves all robots.
        """
        p = _points(points, "points")
        others = np.asarray(others, dtype=float)
        valid = np.asarray(others_valid, dtype=bool)
        if others.ndim != 3 or others.shape[0] != len(p) or others.shape[2] != 2:
            raise InputError(f"mean_shift_target others must have shape ({len(p)}, K, 2), got {others.shape}")
        if valid.shape != others.shape[:2]:
            raise InputError(f"mean_shift_target others_valid must have shape {others.shape[:2]}, got {valid.shape}")
        tab = _stencil_tables(self.shape, float(r_sen), float(r_occ))
        rows, cols = (
            a.reshape(len(p), 1 + others.shape[1])
            for a in self._cell(np.concatenate([p[:, None], others], axis=1).reshape(-1, 2))
        )
        row, col = rows[:, 0], cols[:, 0]
        return self._mean_shift(p, row, col, self._patch(row, col, tab), rows[:, 1:], cols[:, 1:], valid, tab)

    def clique_targets(
        self,
        points: Array,
        valid: npt.NDArray[np.bool_],
        others: npt.NDArray[np.int64],
        r_sen: float,
        r_occ: float,
        mean_shift: bool = True,
    ) -> tuple[npt.NDArray[np.bool_], Array]:
        """Where each member of a clique is drawn by the region: (inside (P,), target (P, 2)).

        points (P, 2) world positions, valid (P,) the real ones; others (P, K) the rows of points that are each
        point's fellow clique members (their valid ones occupy cells within r_occ [m]). A valid point outside the
        region targets the nearest cell no fellow occupies (nearest_free_cell); inside, with mean_shift, the
        mean-shift target within r_sen (mean_shift_target, the same numbers); otherwise its own position. Each
        point's cell is found once for both (the latency path of a drone's planner).
        """
        row, col = self._cell(points)
        if mean_shift:
            tab = _stencil_tables(self.shape, float(r_sen), float(r_occ))
            patch = self._patch(row, col, tab)
            inside = tab.inside[patch] & valid
        else:
            inside = self.shape._has(row, col) & valid
        outside = valid & ~inside
        target = points.copy()
        if outside.any():
            at = np.flatnonzero(outside)
            fellows = others[at]
            target[at] = self._nearest_free(points[at], row[at], col[at], points[fellows], valid[fellows], float(r_occ))
        if mean_shift and inside.any():
            at = np.flatnonzero(inside)
            fellows = others[at]
            target[at] = self._mean_shift(
                points[at], row[at], col[at], patch[at], row[fellows], col[fellows], valid[fellows], tab
            )
        return inside, target

    @staticmethod
    def _patch(row: npt.NDArray[np.int64], col: npt.NDArray[np.int64], tab: _Stencil) -> npt.NDArray[np.intp]:
        """Row of tab.patches (and tab.inside) for robot cells (row, col): its last, empty one off the padded grid."""
        r = tab.radius
        h, w = tab.grid
        pad_row, pad_col = row + r, col + r
        # As unsigned, a negative offset wraps to a huge value, so one comparison bounds both sides.
        on_grid = (pad_row.view(np.uint64) < h) & (pad_col.view(np.uint64) < w)
        return np.where(on_grid, pad_row * w + pad_col, len(tab.inside) - 1)

    def _grid_to_world(self, grid: Array) -> Array:
        """World points (N, 2) at fractional grid coordinates (row, col) (N, 2): to_world of the local point."""
        c, s, cell = math.cos(self.heading), math.sin(self.heading), self.shape.cell_size
        world: Array = (grid - self.shape.origin) @ np.array(
            [[cell * s, -cell * c], [cell * c, cell * s]]
        ) + self.centre
        return world

    def _mean_shift(
        self,
        p: Array,
        row: npt.NDArray[np.int64],
        col: npt.NDArray[np.int64],
        patch: npt.NDArray[np.intp],
        o_row: npt.NDArray[np.int64],
        o_col: npt.NDArray[np.int64],
        o_valid: npt.NDArray[np.bool_],
        tab: _Stencil,
    ) -> Array:
        """mean_shift_target from grid cells: robots (P, 2) in cells (row, col) (P,) with stencil rows `patch`, their
        others in cells (o_row, o_col) (P, K), o_valid (P, K)."""
        reach = tab.reach
        d_row, d_col = o_row - row[:, None] + reach, o_col - col[:, None] + reach
        near = o_valid & (d_row.view(np.uint64) <= 2 * reach) & (d_col.view(np.uint64) <= 2 * reach)
        occ_idx = np.where(near, d_row * (2 * reach + 1) + d_col, len(tab.occupied) - 1)
        free = tab.patches[patch] & ~np.bitwise_or.reduce(tab.occupied[occ_idx], axis=1)
        byte_index = free.astype(np.intp)
        byte_index += tab.byte_base
        w_sum, w_row, w_col = np.add.reduce(np.take(tab.byte_sums, byte_index, axis=1), axis=-1)
        has = w_sum > 0
        grid = np.array([w_row, w_col]).T / np.where(has, w_sum, 1.0)[:, None]
        grid[:, 0] += row
        grid[:, 1] += col
        return np.where(has[:, None], self._grid_to_world(grid), p)


def _free_nearest(cells: Array, p: Array, others: Array, r_occ: float, fallback: Array) -> Array:
    """The cell of cells (n, 2) nearest to p (2,) that no point of others (K, 2) lies within r_occ of; `fallback`
    when every cell is occupied (the full scan of RegionView._nearest_free, first index among equal distances)."""
    rel = cells - p
    d2 = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]
    blocked = np.any(np.linalg.norm(cells[:, None, :] - others[None, :, :], axis=-1) < r_occ, axis=-1)
    d2[blocked] = np.inf
    k = int(np.argmin(d2))
    return cells[k] if math.isfinite(d2[k]) else fallback


class _Stencil(NamedTuple):
    """Bit-packed mean-shift tables for one (shape, r_sen, r_occ); S stencil offsets packed into B bytes.

    radius  : stencil half-width R [cells]; grid: the bitmap's (H + 2R, W + 2R), padded by R on every side
    patches : (P_grid + 1, B) uint8: the shape cells under the stencil for every robot cell of the padded grid
              (row-major), last row empty; inside (P_grid + 1,) bool: whether that robot cell is a shape cell
    reach   : largest |offset| of another robot that can occupy a stencil cell [cells]; occupied ((2·reach + 1)² + 1,
              B) uint8: the stencil cells within r_occ of another robot at each (d_row, d_col), last row empty
    byte_sums : (3, B·256) for byte b holding value v: the sums over its set bits of the stencil weights f(‖s‖·l/r_sen),
              f·d_row and f·d_col — so a robot's weighted sums are B lookups, not an (S,)-long dot product;
              byte_base (B,) = 256·b, byte b's first column
    """

    radius: int
    grid: tuple[int, int]
    patches: npt.NDArray[np.uint8]
    inside: npt.NDArray[np.bool_]
    reach: int
    occupied: npt.NDArray[np.uint8]
    byte_sums: Array
    byte_base: npt.NDArray[np.intp]


def _stencil_offsets(shape: Shape, r_sen: float) -> tuple[int, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The mean-shift stencil of a shape's cells: its radius R in cells and the (row, col) offsets within r_sen;
    InputError naming r_sen and the cell size when its tables would pass _MAX_TABLE_BYTES."""
    cell = shape.cell_size
    radius = int(math.floor(r_sen / cell))
    h, w = shape.mask.shape
    too_large = InputError(
        f"mean shift r_sen = {r_sen} m spans {2 * radius + 1} cells of {cell:.3g} m: too large a stencil"
    )
    if (h + 2 * radius) * (w + 2 * radius) * radius * radius // 4 > _MAX_TABLE_BYTES:  # a bound below, cheap
        raise too_large
    span = np.arange(-radius, radius + 1)
    d_row, d_col = (a.ravel() for a in np.meshgrid(span, span, indexing="ij"))
    keep = np.hypot(d_row, d_col) * cell < r_sen
    d_row, d_col = d_row[keep], d_col[keep]
    if (h + 2 * radius) * (w + 2 * radius) * ((len(d_row) + 7) // 8) > _MAX_TABLE_BYTES:
        raise too_large
    return radius, d_row, d_col


def check_stencil(shape: Shape, r_sen: float) -> None:
    """InputError when the shape's mean-shift tables for r_sen would be too large (before they are built)."""
    if not (math.isfinite(r_sen) and r_sen > 0):
        raise InputError(f"mean shift r_sen must be a positive number of metres, got {r_sen!r}")
    _stencil_offsets(shape, r_sen)


@lru_cache(maxsize=16)
def _stencil_tables(shape: Shape, r_sen: float, r_occ: float) -> _Stencil:
    """Build the `_Stencil` of a shape once per (r_sen, r_occ)."""
    if not (math.isfinite(r_sen) and r_sen > 0):
        raise InputError(f"mean shift r_sen must be a positive number of metres, got {r_sen!r}")
    if not (math.isfinite(r_occ) and r_occ >= 0):
        raise InputError(f"mean shift r_occ must be a non-negative number of metres, got {r_occ!r}")
    cell = shape.cell_size
    radius, d_row, d_col = _stencil_offsets(shape, r_sen)
    f = raised_cosine(np.hypot(d_row, d_col) * cell / r_sen)
    n_bytes = (len(f) + 7) // 8
    h, w = shape.mask.shape
    grid = (h + 2 * radius) * (w + 2 * radius)
    # patches: the cell at offset (dr, dc) of robot cell (a − R, b − R) is padded[a + R + dr, b + R + dc].
    padded = np.pad(shape.mask, 2 * radius)
    patches = np.zeros((grid + 1, n_bytes), dtype=np.uint8)
    patches[:-1] = _pack_shifts(padded, radius + d_row, radius + d_col, (h + 2 * radius, w + 2 * radius))
    inside = np.zeros(grid + 1, dtype=bool)
    inside[:-1] = np.pad(shape.mask, radius).reshape(-1)
    # occupied: stencil cell s is within r_occ of another robot at (o_row, o_col) when ‖(dr, dc) − o‖·cell ≤ r_occ;
    # on a disc table centred at (reach + R, reach + R) that is disc[R − dr + reach + o_row, R − dc + reach + o_col]
    # (the disc is symmetric), so the (2·reach + 1)² others are again one shifted view per stencil offset.
    reach = radius + int(math.ceil(r_occ / cell)) + 1
    span = np.arange(-(reach + radius), reach + radius + 1)
    disc = np.hypot(span[:, None], span[None, :]) * cell <= r_occ
    occupied = np.zeros(((2 * reach + 1) ** 2 + 1, n_bytes), dtype=np.uint8)
    occupied[:-1] = _pack_shifts(disc, radius - d_row, radius - d_col, (2 * reach + 1, 2 * reach + 1))
    weights = np.zeros((n_bytes * 8, 3))
    weights[: len(f)] = np.stack([f, f * d_row, f * d_col], axis=1)
    bits = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1)  # (256, 8), same bit order as packbits
    byte_sums = np.ascontiguousarray(np.einsum("vj,bjc->cbv", bits, weights.reshape(n_bytes, 8, 3)).reshape(3, -1))
    byte_base = 256 * np.arange(n_bytes, dtype=np.intp)
    for table in (patches, inside, occupied, byte_sums, byte_base):
        table.setflags(write=False)
    return _Stencil(radius, (h + 2 * radius, w + 2 * radius), patches, inside, reach, occupied, byte_sums, byte_base)


FREE_SEARCH = 64
"""Shape cells around a point's nearest cell (its nearest ones) among which nearest_free_cell picks."""


class _Nearest(NamedTuple):
    """Grid tables of one shape for nearest_free_cell.

    pad  : cells of padding on every side of the bitmap; near (H + 2·pad, W + 2·pad) int32: the index (into
           Shape.cells) of the shape cell nearest to every cell of the padded grid (points beyond it are
           clamped onto its border)
    ring : (n, min(n, FREE_SEARCH)) int32: each shape cell's nearest shape cells, itself first
    """

    pad: int
    near: npt.NDArray[np.int32]
    ring: npt.NDArray[np.int32]


@lru_cache(maxsize=16)
def _nearest_tables(shape: Shape) -> _Nearest:
    """Build the `_Nearest` tables of a shape once (scipy's exact Euclidean distance transform, a KD-tree)."""
    from scipy.ndimage import distance_transform_edt

    h, w = shape.mask.shape
    pad = max(h, w)
    rows, cols = np.nonzero(shape.mask)
    index = np.full((h, w), -1, dtype=np.int32)
    index[rows, cols] = np.arange(len(rows), dtype=np.int32)
    at = distance_transform_edt(~np.pad(shape.mask, pad), return_distances=False, return_indices=True)
    near = np.ascontiguousarray(index[at[0] - pad, at[1] - pad])
    k = min(shape.n, FREE_SEARCH)
    ring = shape.tree.query(shape.cells, k=k)[1].reshape(shape.n, k)
    ring[:, 0] = np.arange(shape.n)  # itself first, whatever the tie order among coincident distances
    ring = np.ascontiguousarray(ring.astype(np.int32))
    for table in (near, ring):
        table.setflags(write=False)
    return _Nearest(pad, near, ring)


def prepare(shape: Shape, r_sen: float, r_occ: float) -> None:
    """Build a shape's lookup tables now (the costly part of the first plan in it): nearest cells and mean shift."""
    _nearest_tables(shape)
    _stencil_tables(shape, float(r_sen), float(r_occ))


def _pack_shifts(
    image: Mask, row0: npt.NDArray[np.int64], col0: npt.NDArray[np.int64], size: tuple[int, int]
) -> npt.NDArray[np.uint8]:
    """(H·W, ⌈S/8⌉) uint8, row-major over size = (H, W): bit s (packbits' order) of pixel (a, b) is
    image[row0[s] + a, col0[s] + b] — one shifted view of the image per bit, OR-ed into its byte's plane."""
    h, w = size
    n_bytes = (len(row0) + 7) // 8
    shifted = [image.astype(np.uint8) << np.uint8(7 - bit) for bit in range(8)]
    out = np.empty((h * w, n_bytes), dtype=np.uint8)
    plane = np.empty((h, w), dtype=np.uint8)
    for byte in range(n_bytes):
        plane[:] = 0
        for bit, (r, c) in enumerate(zip(row0[8 * byte : 8 * byte + 8], col0[8 * byte : 8 * byte + 8], strict=True)):
            plane |= shifted[bit][r : r + h, c : c + w]
        out[:, byte] = plane.reshape(-1)
    return out


def _points(points: Array, name: str) -> Array:
    """Validate world points as (P, 2) floats."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name} must have shape (P, 2), got {p.shape}")
    return p


def region_at(shape: Shape, trajectory: Trajectory, t: float) -> RegionView:
    """The region `shape` posed by `trajectory` at time t [s]."""
    centre, heading, velocity = trajectory.pose(t)
    return RegionView(shape, centre, heading, velocity)
