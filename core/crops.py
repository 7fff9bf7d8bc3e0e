"""Crops around the insertion point from the nominal calibration (the same for sim and real cameras).

A virtual pinhole camera at the real camera's centre looks straight at the nominal hole, turned so
that the insertion direction points down the crop, with its focal length set so that the crop's
`r` pixels span `span` metres at the hole. Undistortion, rotation and scaling are one remap."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from core.backend import Frame, PixelWindow
from core.cameras import WINDOW_MARGIN_PX, project, window_around
from core.cell_config import CameraConfig, CellConfig
from core.geometry import MM, Vector
from core.plan import CyclePlan
from core.recipe import Recipe
from core.servo_geometry import error_direction


@dataclass(frozen=True)
class CropGeometry:
    """Everything servoing needs to know about one camera's crop."""

    camera: str
    size_px: int
    span_m: float
    depth_m: float  # distance from the camera to the nominal hole
    focal_px: float  # the virtual camera's focal length: size_px * depth_m / span_m
    error_direction: Vector  # u_j in the cell frame
    camera_from_virtual: NDArray[np.float64]  # rotation, virtual crop camera -> real camera
    virtual_intrinsics: NDArray[np.float64]


def crop_geometry(camera: CameraConfig, hole: Vector, direction: Vector, size_px: int, span_m: float) -> CropGeometry:
    cell_from_camera = camera.extrinsics.cell_from_camera()
    centre = cell_from_camera.position
    forward = np.asarray(hole, dtype=float) - centre
    depth = float(np.linalg.norm(forward))
    z = forward / depth
    down = np.asarray(direction, dtype=float) - z * (z @ np.asarray(direction, dtype=float))
    if np.linalg.norm(down) < 1e-9:
        raise ValueError(f"camera {camera.name} looks along the insertion direction")
    y = down / np.linalg.norm(down)
    x = np.cross(y, z)
    cell_from_virtual = np.stack([x, y, z], axis=1)
    focal = size_px * depth / span_m
    k_virtual = np.array([[focal, 0.0, size_px / 2], [0.0, focal, size_px / 2], [0.0, 0.0, 1.0]])
    return CropGeometry(
        camera=camera.name,
        size_px=size_px,
        span_m=span_m,
        depth_m=depth,
        focal_px=focal,
        error_direction=error_direction(direction, centre, hole),
        camera_from_virtual=cell_from_camera.rotation.T @ cell_from_virtual,
        virtual_intrinsics=k_virtual,
    )


def crop_corners(camera: CameraConfig, hole: Vector, geometry: CropGeometry) -> list[Vector]:
    """The crop's four corners, in the cell frame, in the plane through the hole that it images."""
    half = geometry.span_m / 2
    cell_from_virtual = camera.extrinsics.cell_from_camera().rotation @ geometry.camera_from_virtual
    x_axis, y_axis = cell_from_virtual[:, 0], cell_from_virtual[:, 1]
    return [np.asarray(hole, dtype=float) + sx * half * x_axis + sy * half * y_axis for sx in (-1, 1) for sy in (-1, 1)]


def crop_window(camera: CameraConfig, hole: Vector, geometry: CropGeometry) -> PixelWindow:
    """The readout window around the hole: `camera.window_px` wide, or wider where the crop needs it."""
    (u0, v0), _ = project(camera, hole)
    reach = max(float(np.max(np.abs(project(camera, corner)[0] - (u0, v0)))) for corner in crop_corners(camera, hole, geometry))
    needed = int(np.ceil(2 * (reach + WINDOW_MARGIN_PX))) + 2
    return window_around(camera, hole, max(camera.window_px, min(needed, camera.intrinsics.width, camera.intrinsics.height)))


def cut_crop(frame: Frame, camera: CameraConfig, geometry: CropGeometry) -> NDArray[np.uint8]:
    """The canonical crop (size_px x size_px RGB) from a frame's sensor window."""
    intrinsics = camera.intrinsics
    k_window = intrinsics.matrix().copy()
    k_window[0, 2] -= frame.window.x0
    k_window[1, 2] -= frame.window.y0
    # initUndistortRectifyMap's R maps the real camera's rays to the new (virtual) camera's.
    map_x, map_y = cv2.initUndistortRectifyMap(
        k_window,
        np.asarray(intrinsics.distortion, dtype=float),
        geometry.camera_from_virtual.T,
        geometry.virtual_intrinsics,
        (geometry.size_px, geometry.size_px),
        cv2.CV_32FC1,
    )
    crop = cv2.remap(frame.image, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    return np.asarray(crop, dtype=np.uint8)


@dataclass(frozen=True)
class ServoViews:
    """Per camera: its calibration, its crop geometry and the sensor window read out for it; the
    point on the board all the crops are centred on."""

    cameras: dict[str, CameraConfig]
    crops: dict[str, CropGeometry]
    windows: dict[str, PixelWindow]
    centre: Vector


def crop_centre(recipe: Recipe, plan: CyclePlan) -> Vector:
    """Where the crops look: the nominal hole of the component's origin, or of `servo.crop_pin`."""
    if recipe.servo.crop_pin is None:
        return np.asarray(plan.hole, dtype=float)
    a, b = plan.pin_offsets[recipe.servo.crop_pin]
    return np.asarray(plan.hole, dtype=float) + a * plan.basis[0] + b * plan.basis[1]


def servo_views(cell: CellConfig, recipe: Recipe, plan: CyclePlan) -> ServoViews:
    cameras = {camera.name: camera for camera in cell.cameras}
    size, span = recipe.servo.crop_size_px, recipe.servo.crop_span_mm * MM
    centre = crop_centre(recipe, plan)
    crops = {name: crop_geometry(camera, centre, plan.direction, size, span) for name, camera in cameras.items()}
    return ServoViews(
        cameras=cameras,
        crops=crops,
        windows={name: crop_window(camera, centre, crops[name]) for name, camera in cameras.items()},
        centre=centre,
    )
