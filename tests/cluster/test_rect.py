"""Minimum-area oriented rectangle (rotating calipers) and the 2D convex hull."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.cluster.rect import convex_hull_2d, min_area_rect


def _contains(points, origin, axis_u, size, tol=1e-9):
    axis_v = np.array([-axis_u[1], axis_u[0]])
    d = points - origin
    s, t = d @ axis_u, d @ axis_v
    return bool(np.all(s >= -tol) and np.all(s <= size[0] + tol) and np.all(t >= -tol)
                and np.all(t <= size[1] + tol))


def test_rotated_rectangle_is_recovered():
    rng = np.random.default_rng(1)
    ang = 0.3
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    pts = rng.uniform([0, 0], [4, 1], size=(500, 2))
    pts = np.concatenate([pts, [[0, 0], [4, 0], [4, 1], [0, 1]]]) @ rot.T + [3, -2]
    origin, u, size = min_area_rect(pts)
    assert np.allclose(sorted(size), [1, 4], atol=1e-9)
    assert size[0] >= size[1]  # u along the longer side
    assert abs(abs(u @ rot[:, 0]) - 1) < 1e-9
    assert _contains(pts, origin, u, size)


def test_min_area_beats_every_sampled_orientation():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(300, 2)) * [3, 1]
    origin, u, size = min_area_rect(pts)
    assert _contains(pts, origin, u, size)
    for a in np.linspace(0, np.pi / 2, 721):
        c, s = np.cos(a), np.sin(a)
        pu = pts @ [c, s]
        pv = pts @ [-s, c]
        assert size[0] * size[1] <= (np.ptp(pu) * np.ptp(pv)) * (1 + 1e-9)


def test_order_independent():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, size=(200, 2))
    a = min_area_rect(pts)
    b = min_area_rect(pts[rng.permutation(len(pts))])
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_degenerate_sets():
    o, u, size = min_area_rect(np.array([[1.0, 2.0]] * 5))
    assert np.allclose(o, [1, 2]) and np.allclose(size, 0)
    line = np.array([[0, 0], [1, 1], [2, 2], [0.5, 0.5]], float)
    o, u, size = min_area_rect(line)
    assert size[0] == pytest.approx(np.sqrt(8)) and size[1] == pytest.approx(0, abs=1e-12)
    assert _contains(line, o, u, size)


def test_hull_is_convex_and_ccw():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(2000, 2))
    h = convex_hull_2d(pts)
    e = np.roll(h, -1, 0) - h
    cross = e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0]
    assert np.all(cross > 0)
    # every point inside
    for i in range(len(h)):
        a, b = h[i], h[(i + 1) % len(h)]
        assert np.all((b[0] - a[0]) * (pts[:, 1] - a[1]) - (b[1] - a[1]) * (pts[:, 0] - a[0]) >= -1e-12)
