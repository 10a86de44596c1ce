"""The bounded Voronoi cells of lecture 06 on configurations with known cells, against a Monte
Carlo nearest-site count, and against scipy's Voronoi diagram where scipy is installed."""

import numpy as np
import pytest

from course_lib.envs.pursuit_evasion import WALL, polygon_area, shared_edge, voronoi_cell, voronoi_cells


def _as_set(verts, decimals=9):
    return {tuple(np.round(v, decimals)) for v in np.asarray(verts)}


def test_polygon_area_shoelace():
    assert polygon_area([[0, 0], [1, 0], [1, 1], [0, 1]]) == pytest.approx(1.0)
    assert polygon_area([[0, 0], [0, 1], [1, 1], [1, 0]]) == pytest.approx(-1.0)  # clockwise
    assert polygon_area([[0, 0], [4, 0], [0, 3]]) == pytest.approx(6.0)
    assert polygon_area(np.zeros((2, 2))) == 0.0


def test_two_points_split_the_arena_into_half_planes():
    cells = voronoi_cells(np.array([[30.0, 50.0], [70.0, 50.0]]))
    (v0, l0), (v1, l1) = cells
    assert _as_set(v0) == {(0, 0), (50, 0), (50, 100), (0, 100)}
    assert _as_set(v1) == {(50, 0), (100, 0), (100, 100), (50, 100)}
    assert polygon_area(v0) == pytest.approx(5000) and polygon_area(v1) == pytest.approx(5000)
    L, m = shared_edge(v0, l0, 1)
    assert L == pytest.approx(100) and m == pytest.approx([50, 50])
    assert sorted(l0.tolist()) == [WALL, WALL, WALL, 1]
    # on the diagonal the bisector x + y = 100 cuts the square into two triangles
    (v0, _), (v1, _) = voronoi_cells(np.array([[20.0, 20.0], [80.0, 80.0]]))
    assert _as_set(v0) == {(0, 0), (100, 0), (0, 100)}
    assert polygon_area(v0) == pytest.approx(5000) and polygon_area(v1) == pytest.approx(5000)


def test_four_symmetric_points_give_the_quadrants():
    sites = np.array([[25.0, 25.0], [75.0, 25.0], [25.0, 75.0], [75.0, 75.0]])
    cells = voronoi_cells(sites)
    corners = [(0, 0), (100, 0), (0, 100), (100, 100)]
    for (verts, _labels), site, corner in zip(cells, sites, corners):
        assert polygon_area(verts) == pytest.approx(2500)
        lo = np.minimum(site - 25, site + 25)
        assert _as_set(verts) == {(lo[0], lo[1]), (lo[0] + 50, lo[1]), (lo[0] + 50, lo[1] + 50),
                                  (lo[0], lo[1] + 50)}
        assert corner in _as_set(verts)
    verts, labels = cells[0]
    assert sorted(labels.tolist()) == [WALL, WALL, 1, 2]
    L, m = shared_edge(verts, labels, 1)
    assert L == pytest.approx(50) and m == pytest.approx([50, 25])
    assert shared_edge(verts, labels, 3) == (0.0, None)  # diagonal neighbours touch in a point only


def test_rectangular_box_and_coincident_sites():
    (v0, _), (v1, _) = voronoi_cells(np.array([[10.0, 5.0], [30.0, 5.0]]), size=(40.0, 10.0))
    assert polygon_area(v0) == pytest.approx(200) and polygon_area(v1) == pytest.approx(200)
    verts, labels = voronoi_cell(np.array([[10.0, 10.0], [10.0, 10.0]]), 0)
    assert polygon_area(verts) == pytest.approx(10_000)  # a twin is ignored, not a 0-area cut
    with pytest.raises(ValueError, match="shape"):
        voronoi_cell(np.zeros((3, 3)), 0)


@pytest.mark.parametrize("seed", range(4))
def test_random_cells_tile_the_arena_and_match_nearest_site_counts(seed):
    rng = np.random.default_rng(seed)
    n = 5
    sites = rng.uniform(0, 100, (n, 2))
    cells = voronoi_cells(sites)
    areas = np.array([polygon_area(v) for v, _ in cells])
    assert np.all(areas > 0)
    assert areas.sum() == pytest.approx(10_000, rel=1e-9)
    for i, (verts, labels) in enumerate(cells):
        # every corner is at least as close to its own site as to any other, and inside the arena
        d = np.linalg.norm(verts[:, None, :] - sites[None], axis=2)
        assert np.all(d[:, i] <= d.min(axis=1) + 1e-9)
        assert np.all((verts >= -1e-9) & (verts <= 100 + 1e-9))
        # the closest other site is always a Voronoi neighbour (the midpoint lies on the cell's edge)
        others = [j for j in range(n) if j != i]
        j = others[int(np.argmin(np.linalg.norm(sites[others] - sites[i], axis=1)))]
        assert shared_edge(verts, labels, j)[0] > 0
        # an edge labelled j lies on the bisector of i and j
        nxt = np.roll(verts, -1, axis=0)
        for k, lab in enumerate(labels):
            if lab != WALL:
                for q in (verts[k], nxt[k]):
                    assert np.linalg.norm(q - sites[i]) == pytest.approx(np.linalg.norm(q - sites[lab]))
    # Monte Carlo: the share of uniform points nearest to each site estimates its area
    q = rng.uniform(0, 100, (200_000, 2))
    nearest = np.argmin(np.linalg.norm(q[:, None, :] - sites[None], axis=2), axis=1)
    share = np.bincount(nearest, minlength=n) / len(q)
    se = np.sqrt(share * (1 - share) / len(q))
    assert np.all(np.abs(share - areas / 10_000) < 5 * se + 1e-9)


def test_agrees_with_scipy_on_interior_vertices():
    spatial = pytest.importorskip("scipy.spatial")
    rng = np.random.default_rng(11)
    sites = rng.uniform(20, 80, (6, 2))
    vor = spatial.Voronoi(sites)
    ours = [voronoi_cell(sites, i)[0] for i in range(len(sites))]
    for i, region_index in enumerate(vor.point_region):
        region = vor.regions[region_index]
        inside = [vor.vertices[v] for v in region if v >= 0 and np.all((vor.vertices[v] > 0)
                                                                         & (vor.vertices[v] < 100))]
        for v in inside:  # scipy's finite vertices inside the arena are corners of our cell
            assert np.min(np.linalg.norm(ours[i] - v, axis=1)) < 1e-7
