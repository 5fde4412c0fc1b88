"""Pareto fronts of (time, error) points, and the image error a setting is ranked by."""
from __future__ import annotations

import numpy as np


def image_error(row: dict) -> float:
    """The FLIP a sweep row is ranked by: against the path-traced original where it was measured
    (``flip_pathtraced``), else against the renderer's own original LoD (``flip``, which shares
    the renderer's approximations and is only the fallback)."""
    return float(row.get("flip_pathtraced", row["flip"]))


def image_error_name(rows: list[dict]) -> str:
    """Axis / heading text for the error ``image_error`` gives on these rows."""
    if rows and all("flip_pathtraced" in r for r in rows):
        return "FLIP against the path-traced original"
    return "FLIP against the renderer's original LoD"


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
