"""Shapes as cell bitmaps: constructors, frames, lookups and the mean-shift target of eq. msVs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image, ImageDraw

from planner.errors import InputError
from planner.shapes import RegionView, Shape, check_stencil, region_at
from planner.trajectory import Static


def disc_shape(radius_cells: int = 20, cell: float = 0.025) -> Shape:
    r = np.arange(-radius_cells, radius_cells + 1)
    return Shape(np.hypot(*np.meshgrid(r, r, indexing="ij")) <= radius_cells, cell)


def test_square_shape_frame_and_sizes():
    s = Shape(np.ones((3, 3), dtype=bool), 0.1)
    assert s.n == 9 and s.size == pytest.approx(0.3) and s.area == pytest.approx(0.09)
    assert s.origin == (1.0, 1.0)
    # row 0 is the top (largest y); columns grow along +x
    assert s.cells[0] == pytest.approx([-0.1, 0.1]) and s.cells[-1] == pytest.approx([0.1, -0.1])
    assert np.allclose(s.cells.mean(axis=0), 0.0)


def test_region_frames_inside_and_nearest_cell():
    s = Shape(np.ones((3, 5), dtype=bool), 0.1)  # 0.5 m along local x, 0.3 m along y
    view = RegionView(s, centre=[2.0, -1.0], heading=math.pi / 2, velocity=[0.0, 0.1])
    pts = np.array([[2.0, -0.8], [2.2, -1.0], [2.0, -1.24], [5.0, 5.0]])
    assert np.allclose(view.to_world(view.to_local(pts)), pts)
    # local +x points along world +y: 0.2 m along world y is inside, 0.2 m along world x is not (half-height 0.15)
    assert view.inside(pts).tolist() == [True, False, True, False]
    assert view.nearest_cell(np.array([[2.0, 1.0]]))[0] == pytest.approx([2.0, -0.8])
    assert view.cells_world().shape == (15, 2)
    assert np.allclose(view.cells_world().mean(axis=0), [2.0, -1.0])


def test_nearest_free_cell_skips_cells_another_robot_occupies():
    s = Shape(np.ones((1, 9), dtype=bool), 0.1)  # a row of 9 cells, x = -0.4 .. 0.4 at y = 0
    view = RegionView(s, centre=[0.0, 0.0], heading=0.0)
    p = np.array([[0.6, 0.0], [0.6, 0.0], [0.6, 0.0]])
    others = np.array([[[0.4, 0.0]], [[0.4, 0.0]], [[9.0, 9.0]]])
    valid = np.array([[True], [False], [True]])
    got = view.nearest_free_cell(p, others, valid, r_occ=0.15)
    # an occupier at x = 0.4 covers the cells at 0.4 and 0.3 (0.2 away is free); invalid or far ones cover nothing
    assert got == pytest.approx(np.array([[0.2, 0.0], [0.4, 0.0], [0.4, 0.0]]))
    everywhere = np.array([[[0.0, 0.0]]])
    assert view.nearest_free_cell(p[:1], everywhere, valid[:1], r_occ=5.0) == pytest.approx(np.array([[0.4, 0.0]]))


def test_nearest_free_cell_looks_past_its_ring_when_the_ring_is_occupied():
    # A bar 3 cells thick: a robot 0.1 m above its middle, another 0.1 m below it. Every cell of the first's ring
    # (the FREE_SEARCH cells around its nearest one, ±0.1 m along the bar) lies within r_occ of the other; the
    # nearest free cell of the whole bar is ~0.39 m along it (the occupied one in between held them face to face).
    s = Shape(np.ones((3, 100), dtype=bool), 0.02)
    view = RegionView(s, centre=[0.0, 0.0], heading=0.0)
    p, other = np.array([[0.0, 0.1]]), np.array([[[0.0, -0.1]]])
    got = view.nearest_free_cell(p, other, np.ones((1, 1), dtype=bool), r_occ=0.4)[0]
    cells = view.cells_world()
    free = np.linalg.norm(cells - other[0, 0], axis=1) >= 0.4
    d = np.where(free, np.linalg.norm(cells - p[0], axis=1), np.inf)
    assert got == pytest.approx(cells[np.argmin(d)])
    assert np.linalg.norm(got - other[0, 0]) >= 0.4 and abs(got[0]) == pytest.approx(0.39, abs=0.011)
    # the nearest cell still, when no cell of the shape is free
    assert view.nearest_free_cell(p, other, np.ones((1, 1), dtype=bool), r_occ=9.0)[0] == pytest.approx([0.01, 0.02])


def brute_mean_shift(view: RegionView, p, others, valid, r_sen, r_occ):
    """Eq. msVs by a loop over robots and cells, with p_i and its others snapped to cell centres."""
    s, size = view.shape, view.shape.cell_size
    out = []
    for i in range(len(p)):
        r, c = s.index(view.to_local(p[i]))
        q = np.array([(c - s.origin[1]) * size, (s.origin[0] - r) * size])
        snapped = []
        for k in np.flatnonzero(valid[i]):
            rk, ck = s.index(view.to_local(others[i, k]))
            snapped.append([(ck - s.origin[1]) * size, (s.origin[0] - rk) * size])
        num, den = np.zeros(2), 0.0
        for cell in s.cells:
            d = np.linalg.norm(cell - q)
            if d >= r_sen or any(np.linalg.norm(cell - o) <= r_occ for o in snapped):
                continue
            w = 0.5 * (1 + math.cos(math.pi * d / r_sen))
            num, den = num + w * cell, den + w
        out.append(view.to_world(num / den) if den > 0 else p[i])
    return np.array(out)


def test_mean_shift_matches_brute_force_on_rotated_blob():
    rng = np.random.default_rng(3)
    mask = np.zeros((30, 40), dtype=bool)
    mask[5:25, 3:20] = True
    mask[12:18, 20:37] = True
    view = RegionView(Shape(mask, 0.05), centre=[1.0, 2.0], heading=0.7)
    p = view.to_world(rng.uniform(-1.3, 1.3, (25, 2)))
    others = p[rng.integers(0, 25, (25, 3))] + rng.normal(0, 0.1, (25, 3, 2))
    valid = rng.random((25, 3)) < 0.7
    got = view.mean_shift_target(p, others, valid, r_sen=0.5, r_occ=0.3)
    want = brute_mean_shift(view, p, others, valid, 0.5, 0.3)
    assert np.abs(got - want).max() < 1e-5
    moved = np.linalg.norm(got - p, axis=1) > 0
    assert 5 < moved.sum() < 25  # some robots have free cells in range, the far ones do not


def test_mean_shift_centre_robot_on_a_disc_stays_put_and_flees_an_occupier():
    view = RegionView(disc_shape(), centre=[3.0, 4.0])
    p = np.array([[3.0, 4.0]])
    none = view.mean_shift_target(p, np.zeros((1, 3, 2)), np.zeros((1, 3), dtype=bool), 0.4, 0.2)
    assert none == pytest.approx(p, abs=1e-9)
    occupier = np.array([[[3.2, 4.0], [0.0, 0.0], [0.0, 0.0]]])
    valid = np.array([[True, False, False]])
    fled = view.mean_shift_target(p, occupier, valid, 0.4, 0.2)
    assert fled[0, 0] < 3.0 - 0.02  # away from the occupier on +x ...
    assert fled[0, 1] == pytest.approx(4.0, abs=1e-9)  # ... and symmetric about the x axis


def test_mean_shift_far_outside_returns_the_point():
    view = RegionView(disc_shape(), centre=[0.0, 0.0])
    p = np.array([[5.0, 0.0], [0.0, -0.7]])
    got = view.mean_shift_target(p, np.zeros((2, 0, 2)), np.zeros((2, 0), dtype=bool), 0.4, 0.2)
    assert got[0] == pytest.approx(p[0])
    assert 0.0 > got[1, 1] > -0.5  # 0.2 m outside the disc edge: pulled towards the cells in range


def test_text_shape_has_cells_and_a_letter_aspect():
    s = Shape.from_text("S", 2.0, cells=2000)
    h, w = s.mask.shape
    assert abs(s.n / 2000 - 1) < 0.01
    assert s.size == pytest.approx(2.0)
    assert 1.2 < h / w < 2.0  # an S is taller than wide
    assert s.area == pytest.approx(s.n * s.cell_size**2)
    wide = Shape.from_text("HELLO", 3.0, cell_size=0.03)
    assert wide.cell_size == 0.03 and abs(wide.size - 3.0) < 0.06 and wide.mask.shape[1] > 3 * wide.mask.shape[0]


def test_image_round_trip(tmp_path):
    path = tmp_path / "bar.png"
    img = Image.new("RGB", (100, 80), "white")
    ImageDraw.Draw(img).rectangle([20, 25, 79, 54], fill="black")  # 60 × 30 px
    img.save(path)
    s = Shape.from_image(path, 3.0, cell_size=0.1)
    assert s.mask.shape == (15, 30) and s.mask.all() and s.n == 450
    assert s.size == pytest.approx(3.0)
    clear = tmp_path / "alpha.png"
    rgba = Image.new("RGBA", (200, 200), (0, 0, 0, 0))  # transparent black counts as white
    ImageDraw.Draw(rgba).ellipse([0, 0, 199, 199], fill=(0, 0, 0, 255))
    rgba.save(clear)
    disc = Shape.from_image(clear, 1.0, cells=500)
    assert abs(disc.n / 500 - 1) < 0.015  # a disc's boundary cells tie in groups of 4 or 8
    assert disc.area == pytest.approx(math.pi / 4, rel=0.03)


def test_butterfly_matches_the_paper_and_is_symmetric():
    b = Shape.butterfly()
    assert abs(b.n / 9752 - 1) < 0.01
    assert b.size == pytest.approx(4.4)
    assert 0.02 < b.cell_size < 0.04
    assert np.mean(b.mask != b.mask[:, ::-1]) < 0.01  # wings mirror each other about the body (local y)


def test_sized_for_uses_the_robot_disc_area():
    b = Shape.butterfly(cells=2000).sized_for(10, 0.5)
    assert b.area == pytest.approx(10 * math.pi * 0.25**2)
    assert b.n == Shape.butterfly(cells=2000).n


def test_region_at_poses_the_shape():
    view = region_at(disc_shape(), Static([1.0, 2.0], heading=0.3), 7.0)
    assert view.centre == pytest.approx([1.0, 2.0]) and view.heading == 0.3 and view.velocity == pytest.approx([0, 0])


@pytest.mark.parametrize(
    "build, culprit",
    [
        (lambda tmp: Shape.from_text(" ", 1.0), "' '"),
        (lambda tmp: Shape.from_text("S", 1.0, font=str(tmp / "nope.ttf")), "nope.ttf"),
        (lambda tmp: Shape.from_text("S", -1.0), "size"),
        (lambda tmp: Shape.from_text("S", 1.0, cells=100, cell_size=0.1), "not both"),
        (lambda tmp: Shape.from_text("S", 1.0, cells=0), "cells"),
        (lambda tmp: Shape.from_text("S", 1.0, cell_size=1e-6), r"1000000 cells across 1 m \(cell_size 1e-06\)"),
        (lambda tmp: Shape.from_text("S", 1.0, cells=10**12), r"cells across 1 m \(1000000000000 cells\), more"),
        (lambda tmp: check_stencil(Shape.from_text("S", 1.0, cell_size=0.002), 0.5), "too large a stencil"),
        (lambda tmp: check_stencil(disc_shape(), 1e9), "too large a stencil"),
        (lambda tmp: Shape.from_image(tmp / "missing.png", 1.0), "missing.png"),
        (lambda tmp: Shape.from_image(tmp / "notes.txt", 1.0), "notes.txt"),
        (lambda tmp: Shape.from_image(tmp / "white.png", 1.0), "no dark pixels"),
        (lambda tmp: Shape.from_image(tmp / "white.png", 1.0, threshold=0.0), "threshold"),
        (lambda tmp: Shape(np.zeros((4, 4), dtype=bool), 0.1), "mask"),
        (lambda tmp: disc_shape().sized_for(0, 0.5), "robots"),
        (lambda tmp: RegionView(disc_shape(), centre=[0.0, np.nan]), "centre"),
    ],
)
def test_bad_inputs_name_the_culprit(tmp_path, build, culprit):
    (tmp_path / "notes.txt").write_text("not an image")
    Image.new("L", (10, 10), 255).save(tmp_path / "white.png")
    with pytest.raises(InputError, match=culprit):
        build(tmp_path)


def test_mean_shift_bad_shapes_and_radii():
    view = RegionView(disc_shape())
    p = np.zeros((2, 2))
    with pytest.raises(InputError, match="others"):
        view.mean_shift_target(p, np.zeros((3, 1, 2)), np.ones((3, 1), dtype=bool), 0.4, 0.2)
    with pytest.raises(InputError, match="others_valid"):
        view.mean_shift_target(p, np.zeros((2, 1, 2)), np.ones((2, 2), dtype=bool), 0.4, 0.2)
    with pytest.raises(InputError, match="r_sen"):
        view.mean_shift_target(p, np.zeros((2, 1, 2)), np.ones((2, 1), dtype=bool), 0.0, 0.2)


@pytest.mark.parametrize("mean_shift", [True, False])
def test_clique_targets_are_the_nearest_free_cell_outside_and_the_mean_shift_inside(mean_shift):
    rng = np.random.default_rng(11)
    mask = np.zeros((30, 40), dtype=bool)
    mask[5:25, 3:20] = True
    mask[12:18, 20:37] = True
    view = RegionView(Shape(mask, 0.05), centre=[1.0, 2.0], heading=0.7)
    nodes, m = 4, 30  # 30 cliques of 4 nodes, node-major rows n·M + r as plan() lays them out
    p = view.to_world(rng.uniform(-0.9, 0.9, (nodes * m, 2)))
    valid = rng.random(nodes * m) < 0.8
    fellows = np.array([[((n + j) % nodes) * m + r for j in range(1, nodes)] for n in range(nodes) for r in range(m)])
    inside, target = view.clique_targets(p, valid, fellows, r_sen=0.5, r_occ=0.3, mean_shift=mean_shift)
    np.testing.assert_array_equal(inside, view.inside(p) & valid)
    assert 10 < inside.sum() < valid.sum() - 10  # both kinds are exercised
    out = np.flatnonzero(valid & ~inside)
    np.testing.assert_array_equal(
        target[out], view.nearest_free_cell(p[out], p[fellows[out]], valid[fellows[out]], 0.3)
    )
    at = np.flatnonzero(inside)
    want = view.mean_shift_target(p[at], p[fellows[at]], valid[fellows[at]], 0.5, 0.3) if mean_shift else p[at]
    assert np.abs(target[at] - want).max() < 1e-12
    np.testing.assert_array_equal(target[~valid], p[~valid])  # no target of its own for a padded node
