"""Pareto fronts of (time, error) points."""
from __future__ import annotations


import numpy as np



def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (time, error) no other point beats in both (lower is better),
    sorted by time."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in idx:
        e = points[i][1]
        if np.isfinite(e) and e < best:
            front.append(i)
            best = e
    return front
