"""Nominal camera model: projection with the calibrated intrinsics and extrinsics."""

from __future__ import annotations

import numpy as np

from core.backend import PixelWindow
from core.cell_config import CameraConfig
from core.geometry import Vector


def project(camera: CameraConfig, point_cell: Vector) -> tuple[Vector, float]:
    """Pixel coordinates (u, v) on the full sensor and depth z of a cell-frame point."""
    camera_from_cell = camera.extrinsics.cell_from_camera().inverse()
    p = camera_from_cell.apply(np.asarray(point_cell, dtype=float))
    if p[2] <= 0:
        raise ValueError(f"camera {camera.name}: point is behind the camera")
    k = camera.intrinsics
    return np.array([k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy]), float(p[2])


WINDOW_MARGIN_PX = 4.0  # a point this close to the window's edge is cut by it


def window_around(camera: CameraConfig, point_cell: Vector, size_px: int | None = None) -> PixelWindow:
    """A square readout window centred on a point (clamped to the sensor), `camera.window_px` wide
    unless told otherwise."""
    (u, v), _ = project(camera, point_cell)
    size = camera.window_px if size_px is None else size_px
    k = camera.intrinsics
    x0 = int(np.clip(round(u - size / 2), 0, max(0, k.width - size)))
    y0 = int(np.clip(round(v - size / 2), 0, max(0, k.height - size)))
    return PixelWindow(x0, y0, size, size)
