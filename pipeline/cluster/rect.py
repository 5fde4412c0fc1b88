"""Minimum-area oriented rectangle of a 2D point set (rotating calipers on the convex hull).

The minimum-area enclosing rectangle has one side collinear with a convex-hull edge (Freeman &
Shapira 1975), so trying every hull edge direction is exact. Hull by Andrew's monotone chain
(vectorised sort, short Python loop over hull candidates only), robust to collinear and repeated
points, which scipy's Qhull refuses.
"""
from __future__ import annotations

import numpy as np


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """(H, 2) hull vertices counter-clockwise, no collinear points; fewer than 3 for degenerate sets."""
    p = np.unique(np.asarray(points, float).reshape(-1, 2), axis=0)  # sorted by x then y
    if len(p) <= 2:
        return p

    def half(pts):
        out: list[np.ndarray] = []
        for q in pts:
            while len(out) >= 2:
                o, a = out[-2], out[-1]
                if (a[0] - o[0]) * (q[1] - o[1]) - (a[1] - o[1]) * (q[0] - o[0]) <= 0:
                    out.pop()
                else:
                    break
            out.append(q)
        return out

    # Only points outside the quadrilateral of extreme points can be on the hull: cheap cull.
    ext = p[[np.argmin(p[:, 0]), np.argmin(p[:, 1]), np.argmax(p[:, 0]), np.argmax(p[:, 1])]]
    if len(p) > 64:
        inside = np.ones(len(p), bool)
        quad = ext
        for i in range(4):
            a, b = quad[i], quad[(i + 1) % 4]
            cross = (b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])
            inside &= cross > 0
        p = p[~inside]
    lower = half(p)
    upper = half(p[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull


def min_area_rect(points: np.ndarray):
    """Minimum-area rectangle enclosing (N,2) points.

    Returns (origin (2,), axis_u (2,), size (2,)): the rectangle is origin + s*axis_u*size[0] +
    t*axis_v*size[1] for s, t in [0, 1], with axis_v = axis_u rotated +90 degrees. axis_u is
    along the longer side; ties are broken towards the smallest angle of axis_u in [0, pi), so
    the answer depends on the point set only, not on its order.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("min_area_rect: no points")
    hull = convex_hull_2d(pts)
    if len(hull) == 1:
        return hull[0].copy(), np.array([1.0, 0.0]), np.zeros(2)
    if len(hull) == 2:
        edges = hull[1:] - hull[:1]
    else:
        edges = np.roll(hull, -1, axis=0) - hull
    ang = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)  # rectangle is 90-deg symmetric
    ang = np.sort(ang)
    ang = ang[np.concatenate([[True], np.diff(ang) > 1e-12])]
    c, s = np.cos(ang), np.sin(ang)
    u = np.stack([c, s], 1)
    v = np.stack([-s, c], 1)
    pu = hull @ u.T
    pv = hull @ v.T
    w = pu.max(0) - pu.min(0)
    h = pv.max(0) - pv.min(0)
    area = w * h
    best = np.flatnonzero(area <= area.min() * (1 + 1e-9) + 1e-300)
    k = int(best[0])  # smallest angle among ties
    au, av = u[k], v[k]
    umin, vmin, wu, hv = pu[:, k].min(), pv[:, k].min(), w[k], h[k]
    if hv > wu * (1 + 1e-9):  # make u the longer side: rotate the frame by +90 degrees
        au, av = av, -au
        umin, vmin = vmin, -pu[:, k].max()
        wu, hv = hv, wu
    origin = au * umin + av * vmin
    return origin, au, np.array([wu, hv])
