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


def servoed_offsets(tolerance: float, fine_radius: float, radius: float) -> NDArray[np.float64]:
    """The pattern after servoing: a grid of half the tolerance out to `fine_radius` first (nearest
    first), then the grid of the tolerance out to `radius`, less its points the fine grid made
    redundant.

    Guarantees: a success region that contains a disc of diameter `tolerance / 2` centred within
    `fine_radius` (a part whose bent leads leave a thin lens, near where servoing aimed) contains one
    of the fine points; one that contains a disc of diameter `tolerance` centred within `radius`
    contains one of the points (the coarse grid is a subset of the fine one, so a coarse point inside
    the fine pattern's reach is one of its points)."""
    if fine_radius <= 0:
        return spiral_offsets(tolerance, radius)
    fine = spiral_offsets(tolerance / 2, fine_radius)
    coarse = spiral_offsets(tolerance, radius)
    fine_reach = float(np.hypot(fine[:, 0], fine[:, 1]).max())
    kept = np.hypot(coarse[:, 0], coarse[:, 1]) > fine_reach + 1e-9
    return np.concatenate([fine, coarse[kept]])


def pin_alias_shifts(pin_offsets: NDArray[np.float64], radius: float, limit: int = 4,
                     centre: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Where else a part can look aligned to a camera that sees a row of like pins: shifted by a
    pin-to-pin vector, some pins stand over other pins' holes. The distinct differences between two
    pins' in-plane positions (`pin_offsets`, n x 2) that keep `centre` + the shift within `radius`
    (where the part can be at all), those that put the most pins over holes first, then the shorter;
    at most `limit` of them (k x 2)."""
    points = np.asarray(pin_offsets, dtype=float).reshape(-1, 2)
    origin = np.zeros(2) if centre is None else np.asarray(centre, dtype=float)
    counts: dict[tuple[int, int], int] = {}
    shifts: dict[tuple[int, int], NDArray[np.float64]] = {}
    for i in range(len(points)):
        for j in range(len(points)):
            shift = points[j] - points[i]
            if i == j or float(np.linalg.norm(shift)) == 0.0 or float(np.linalg.norm(origin + shift)) > radius:
                continue
            key = (round(float(shift[0]) * 1e5), round(float(shift[1]) * 1e5))  # to 10 um
            counts[key] = counts.get(key, 0) + 1
            shifts.setdefault(key, shift)
    ranked = sorted(counts, key=lambda key: (-counts[key], float(np.linalg.norm(shifts[key])), key))
    return np.array([shifts[key] for key in ranked[:limit]], dtype=float).reshape(-1, 2)
