"""The isometric-grid spiral search pattern (paper, Fig. 4; DESIGN.md, method step 1)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def grid_spacing(tolerance: float) -> float:
    """Spacing at which the largest empty circle of a triangular grid has diameter `tolerance`."""
    return tolerance * math.sqrt(3) / 2


def spiral_offsets(tolerance: float, radius: float) -> NDArray[np.float64]:
    """In-plane offsets (N, 2) of an isometric grid, nearest first, ring by ring around (0, 0).

    Every point whose distance from the origin is at most `radius` is included, plus the ring
    just outside it, so that a success disc of diameter `tolerance` centred anywhere within
    `radius` contains a grid point of the pattern. Ties in distance are ordered by angle so
    consecutive attempts stay close together.
    """
    if tolerance <= 0 or radius < 0:
        raise ValueError("tolerance must be positive and radius non-negative")
    spacing = grid_spacing(tolerance)
    reach = radius + tolerance / 2
    n = int(math.ceil(reach / (spacing * math.sqrt(3) / 2))) + 1
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    x = spacing * (i + 0.5 * j)
    y = spacing * (math.sqrt(3) / 2) * j
    points = np.stack([x.ravel(), y.ravel()], axis=1)
    distance = np.hypot(points[:, 0], points[:, 1])
    keep = distance <= reach + 1e-12
    points, distance = points[keep], distance[keep]
    angle = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * math.pi)
    order = np.lexsort((np.round(angle, 9), np.round(distance, 9)))
    return points[order]
