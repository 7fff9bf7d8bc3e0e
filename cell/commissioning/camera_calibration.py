"""Camera calibration with a ChArUco board held by the arm: the views the arm is driven to, the
intrinsics from them (cv2.calibrateCamera), and each camera's pose in the robot base frame, by a
direct PnP of every view's corners placed through the known TCP poses and board mount, or by
hand-eye calibration (cv2.calibrateRobotWorldHandEye), which also recovers the mount."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from core.backend import CellBackend, HoldsCalibrationBoard, PixelWindow
from core.cameras import project
from core.cell_config import CameraConfig, CellConfig, Extrinsics, Intrinsics
from core.charuco import BoardDetection, CharucoBoardSpec, detect_board
from core.config_loading import StrictModel
from core.errors import CellError
from core.geometry import MM, Pose, matrix_to_quaternion_wxyz, rotation_from_axis_angle
from core.truth import KnowsCameraPoses

logger = logging.getLogger(__name__)

# The board held 30 mm above the PCB's nominal centre, facing one camera, tilted about its own
# axes: the views OpenCV's calibration needs (tilts give the focal length, offsets the centre).
HOLD_ABOVE_BOARD_M = 0.030
TILTS_DEG = ((0, 0), (30, 0), (-30, 0), (0, 30), (0, -30), (20, 20), (-20, 20), (20, -20), (-20, -20), (0, 0), (10, -10), (-10, 10))
# in the board's plane (x, y) and towards the camera (z): the corners cover the image, and the depths differ
MIN_VIEWS = 6
OUTLIER_FACTOR, OUTLIER_FLOOR_PX = 3.0, 0.1
OFFSETS_MM = ((0.0, 0.0, 0.0), (14.0, 10.0, 10.0), (-14.0, -10.0, -10.0), (14.0, -10.0, 0.0), (-14.0, 10.0, 0.0), (0.0, 0.0, -20.0))


def default_mount(spec: CharucoBoardSpec) -> Pose:
    """tcp_from_board: the board's centre 20 mm below the TCP, its face towards cell -y (where the
    cameras are) when the TCP has the identity orientation."""
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: board x, y, z in the TCP frame
    width, height = spec.size_m
    centre = np.array([0.0, 0.0, -0.020])
    return Pose(centre - rotation @ np.array([width / 2, height / 2, 0.0]), rotation)


def facing(camera: CameraConfig, target: NDArray[np.float64]) -> NDArray[np.float64]:
    """A board rotation whose face looks at `camera` from `target` (board x kept horizontal)."""
    z = target - camera.extrinsics.cell_from_camera().position
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def view_plan(cell: CellConfig, spec: CharucoBoardSpec, views_per_camera: int = 24) -> list[tuple[str, Pose]]:
    """(camera the board faces, cell_from_board) for every view; its centre near the PCB's."""
    target = np.asarray(cell.board.position_mm) * MM + np.array([0.0, 0.0, HOLD_ABOVE_BOARD_M])
    width, height = spec.size_m
    views = []
    for camera in cell.cameras:
        base = facing(camera, target)
        for index in range(views_per_camera):
            about_x, about_y = TILTS_DEG[index % len(TILTS_DEG)]
            dx, dy, dz = OFFSETS_MM[(index + index // len(TILTS_DEG)) % len(OFFSETS_MM)]
            tilt = rotation_from_axis_angle(base[:, 0], math.radians(about_x)) @ rotation_from_axis_angle(base[:, 1], math.radians(about_y))
            rotation = tilt @ base
            centre = target + (base @ np.array([dx, dy, dz])) * MM
            views.append((camera.name, Pose(centre - rotation @ np.array([width / 2, height / 2, 0.0]), rotation)))
    return views


def board_window(camera: CameraConfig, spec: CharucoBoardSpec, cell_from_board: Pose, margin_px: int) -> PixelWindow:
    """The readout window that shows the board where the nominal calibration puts it, with a margin."""
    width, height = spec.size_m
    corners = [cell_from_board.apply(np.array([x, y, 0.0])) for x in (0.0, width) for y in (0.0, height)]
    uv = np.array([project(camera, corner)[0] for corner in corners])
    intrinsics = camera.intrinsics
    x0 = int(max(0, math.floor(uv[:, 0].min()) - margin_px))
    y0 = int(max(0, math.floor(uv[:, 1].min()) - margin_px))
    x1 = int(min(intrinsics.width, math.ceil(uv[:, 0].max()) + margin_px))
    y1 = int(min(intrinsics.height, math.ceil(uv[:, 1].max()) + margin_px))
    return PixelWindow(x0, y0, max(1, x1 - x0), max(1, y1 - y0))


@dataclass
class View:
    """One pose of the board: the arm's reported TCP and, per camera that found it, the corners
    (image points in full-sensor pixels)."""

    tcp: Pose
    detections: dict[str, BoardDetection] = field(default_factory=dict)


def collect_views(
    backend: CellBackend, cell: CellConfig, spec: CharucoBoardSpec, mount: Pose, views_per_camera: int = 24, margin_px: int = 400,
    check_target: Callable[[Pose], None] | None = None, progress: Callable[[int, int], None] | None = None,
) -> list[View]:
    """Drive the arm through `view_plan` (each target checked by `check_target` first), capture
    every camera and detect the board. The board is released whatever happens."""
    if not isinstance(backend, HoldsCalibrationBoard):
        raise CellError(f"the {type(backend).__name__} cannot hold a calibration board")
    cameras = {camera.name: camera for camera in cell.cameras}
    plan = view_plan(cell, spec, views_per_camera)
    mount_inverse = mount.inverse()
    backend.hold_calibration_board(spec, mount)
    views: list[View] = []
    try:
        for index, (_, cell_from_board) in enumerate(plan):
            target = cell_from_board @ mount_inverse
            if check_target is not None:
                check_target(target)
            backend.move_linear(target)
            tcp = backend.tcp_pose()
            windows = {name: board_window(camera, spec, cell_from_board, margin_px) for name, camera in cameras.items()}
            frames = backend.capture(windows)
            view = View(tcp)
            for name, frame in frames.items():
                found = detect_board(spec, frame.image)
                if found is not None:
                    shifted = found.image_points + np.array([frame.window.x0, frame.window.y0], dtype=float)
                    view.detections[name] = BoardDetection(found.ids, found.object_points, shifted)
            views.append(view)
            if progress is not None:
                progress(index + 1, len(plan))
    finally:
        backend.release_calibration_board()
    return views


@dataclass(frozen=True)
class CameraIntrinsicsFit:
    intrinsics: Intrinsics
    rms_px: float  # OpenCV's reprojection RMS over every view
    views: int


def fit_intrinsics(camera: CameraConfig, views: list[View], min_views: int = 6) -> CameraIntrinsicsFit:
    seen = [view.detections[camera.name] for view in views if camera.name in view.detections]
    if len(seen) < min_views:
        raise CellError(f"camera {camera.name}: the board was found in {len(seen)} views, {min_views} needed; "
                        "is it in view, and is the board definition the one printed?")
    size = (camera.intrinsics.width, camera.intrinsics.height)
    object_points = [d.object_points.astype(np.float32) for d in seen]
    image_points = [d.image_points.astype(np.float32) for d in seen]
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_USE_INTRINSIC_GUESS
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(
        object_points, image_points, size, camera.intrinsics.matrix().copy(), np.zeros(5), flags=flags,
    )
    return CameraIntrinsicsFit(_intrinsics(size, matrix, distortion), float(rms), len(seen))


def _intrinsics(size: tuple[int, int], matrix: Any, distortion: Any) -> Intrinsics:
    d = [float(v) for v in np.asarray(distortion).reshape(-1)[:5]]
    return Intrinsics(width=size[0], height=size[1], fx=float(matrix[0, 0]), fy=float(matrix[1, 1]),
                      cx=float(matrix[0, 2]), cy=float(matrix[1, 2]), distortion=(d[0], d[1], d[2], d[3], d[4]))


def _corners_in_cell(name: str, views: list[View], mount: Pose) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Per view that found the board in camera `name`: its corners in the cell frame (through the
    reported TCP and the mount) and in the image."""
    world, image = [], []
    for view in views:
        found = view.detections.get(name)
        if found is not None:
            cell_from_board = view.tcp @ mount
            world.append(np.array([cell_from_board.apply(p) for p in found.object_points]))
            image.append(found.image_points)
    return world, image


def fit_joint(camera: CameraConfig, views: list[View], mount: Pose, distortion_model: str = "k1") -> tuple[CameraIntrinsicsFit, Pose]:
    """Intrinsics and cell_from_camera at once from every view's corners placed in the cell frame
    through the reported TCP and the known mount: one non-planar target the arm has built, whose
    depths the arm knows (a narrow lens's focal length and distance are then no longer confused)."""
    world, image = _corners_in_cell(camera.name, views, mount)
    if len(world) < MIN_VIEWS:
        raise CellError(f"camera {camera.name}: the board was found in {len(world)} views, {MIN_VIEWS} needed; "
                        "is it in view, and is the board definition the one printed?")
    fit, pose = _fit_points(camera, world, image, distortion_model)
    # a view whose corners fit much worse than the others' (a glint, a corner found wrongly) is left out once
    errors = [_rms(camera_points, pixels, fit.intrinsics, pose) for camera_points, pixels in zip(world, image, strict=True)]
    limit = max(OUTLIER_FLOOR_PX, OUTLIER_FACTOR * float(np.median(errors)))
    kept = [i for i, error in enumerate(errors) if error <= limit]
    if len(world) > len(kept) >= MIN_VIEWS:
        logger.info("camera %s: %d of %d views left out (corner RMS above %.3f px)", camera.name, len(world) - len(kept), len(world), limit)
        fit, pose = _fit_points(camera, [world[i] for i in kept], [image[i] for i in kept], distortion_model)
    return fit, pose


def _rms(points: NDArray[np.float64], pixels: NDArray[np.float64], intrinsics: Intrinsics, cell_from_camera: Pose) -> float:
    camera_from_cell = cell_from_camera.inverse()
    rvec, _ = cv2.Rodrigues(camera_from_cell.rotation)
    projected, _ = cv2.projectPoints(points, rvec, camera_from_cell.position, intrinsics.matrix(), np.asarray(intrinsics.distortion))
    return float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - pixels) ** 2, axis=1))))


def _fit_points(
    camera: CameraConfig, world: list[NDArray[np.float64]], image: list[NDArray[np.float64]], distortion_model: str
) -> tuple[CameraIntrinsicsFit, Pose]:
    points, pixels = np.concatenate(world).astype(np.float32), np.concatenate(image).astype(np.float32)
    size = (camera.intrinsics.width, camera.intrinsics.height)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
    if distortion_model in ("none", "k1"):
        flags |= cv2.CALIB_FIX_K2 | cv2.CALIB_ZERO_TANGENT_DIST
    if distortion_model == "none":
        flags |= cv2.CALIB_FIX_K1
    rms, matrix, distortion, rvecs, tvecs = cv2.calibrateCamera(
        [points], [pixels], size, camera.intrinsics.matrix().copy(), np.zeros(5), flags=flags,
    )
    fit = CameraIntrinsicsFit(_intrinsics(size, matrix, distortion), float(rms), len(world))
    return fit, _pose_from_vectors(rvecs[0], tvecs[0]).inverse()


def _pose_from_vectors(rvec: Any, tvec: Any) -> Pose:
    rotation, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float))
    return Pose(np.asarray(tvec, dtype=float).reshape(3), np.asarray(rotation, dtype=float))


def extrinsics_direct(name: str, intrinsics: Intrinsics, views: list[View], mount: Pose) -> tuple[Pose, float]:
    """cell_from_camera from one PnP over every view's corners placed in the base frame through the
    reported TCP and the known mount; and its reprojection RMS (px)."""
    world, image = _corners_in_cell(name, views, mount)
    return _pnp(name, np.concatenate(world), np.concatenate(image), intrinsics)


def _pnp(name: str, points: NDArray[np.float64], pixels: NDArray[np.float64], intrinsics: Intrinsics) -> tuple[Pose, float]:
    """cell_from_camera from cell-frame points and their pixels, and the reprojection RMS (px)."""
    matrix, distortion = intrinsics.matrix(), np.asarray(intrinsics.distortion, dtype=float)
    ok, rvec, tvec = cv2.solvePnP(points, pixels, matrix, distortion, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CellError(f"camera {name}: PnP over the board's corners failed")
    rvec, tvec = cv2.solvePnPRefineLM(points, pixels, matrix, distortion, rvec, tvec)
    cell_from_camera = _pose_from_vectors(rvec, tvec).inverse()
    return cell_from_camera, _rms(points, pixels, intrinsics, cell_from_camera)


def extrinsics_hand_eye(name: str, intrinsics: Intrinsics, views: list[View]) -> tuple[Pose, Pose]:
    """(cell_from_camera, tcp_from_board) by cv2.calibrateRobotWorldHandEye: the camera fixed, the
    board on the arm (the camera plays OpenCV's "world", the board its "camera")."""
    matrix, distortion = intrinsics.matrix(), np.asarray(intrinsics.distortion, dtype=float)
    board_from_camera_r, board_from_camera_t, tcp_from_cell_r, tcp_from_cell_t = [], [], [], []
    for view in views:
        found = view.detections.get(name)
        if found is None:
            continue
        ok, rvec, tvec = cv2.solvePnP(found.object_points, found.image_points, matrix, distortion)
        if not ok:
            continue
        board_from_camera = _pose_from_vectors(rvec, tvec).inverse()
        tcp_from_cell = view.tcp.inverse()
        board_from_camera_r.append(board_from_camera.rotation)
        board_from_camera_t.append(board_from_camera.position.reshape(3, 1))
        tcp_from_cell_r.append(tcp_from_cell.rotation)
        tcp_from_cell_t.append(tcp_from_cell.position.reshape(3, 1))
    if len(board_from_camera_r) < 3:
        raise CellError(f"camera {name}: hand-eye calibration needs the board in 3 views or more")
    camera_from_cell_r, camera_from_cell_t, board_from_tcp_r, board_from_tcp_t = cv2.calibrateRobotWorldHandEye(
        board_from_camera_r, board_from_camera_t, tcp_from_cell_r, tcp_from_cell_t
    )
    camera_from_cell = Pose(np.asarray(camera_from_cell_t, dtype=float).reshape(3), np.asarray(camera_from_cell_r, dtype=float))
    board_from_tcp = Pose(np.asarray(board_from_tcp_t, dtype=float).reshape(3), np.asarray(board_from_tcp_r, dtype=float))
    return camera_from_cell.inverse(), board_from_tcp.inverse()


def pose_error(estimate: Pose, truth: Pose) -> tuple[float, float]:
    """(position error in mm, rotation error in degrees)."""
    position = float(np.linalg.norm(estimate.position - truth.position)) / MM
    relative = estimate.rotation.T @ truth.rotation
    angle = math.degrees(math.acos(float(np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0))))
    return position, angle


@dataclass(frozen=True)
class CameraResult:
    name: str
    intrinsics: Intrinsics
    cell_from_camera: Pose
    rms_px: float
    views: int
    hole_shift_px: float  # where the calibration moves the nominal hole in this camera's image, against the old one
    expected_crop_error_mm: float  # the corner RMS at the hole's scale: how far off a crop may be cut
    truth_error: tuple[float, float] | None = None  # (mm, deg) against the simulator's true pose, where known
    truth_hole_px: float | None = None  # the hole's projection against the true camera's, where known
    nominal_truth_hole_px: float | None = None  # the same with the calibration the cell had before


MAX_RMS_PX = 0.5
MIN_PLACED_CORNERS = 12


def calibrate(
    backend: CellBackend, cell: CellConfig, spec: CharucoBoardSpec, mount: Pose, views_per_camera: int = 24,
    check_target: Callable[[Pose], None] | None = None, progress: Callable[[int, int], None] | None = None,
    search_mm: float = 12.0,
) -> list[CameraResult]:
    """Every camera's intrinsics and pose from views of the board the arm holds (joint fit, the
    lens's k1 free); CellError where a camera did not see the board often enough or fits badly."""
    margin_px = max(_margin_px(camera, cell, search_mm) for camera in cell.cameras)
    views = collect_views(backend, cell, spec, mount, views_per_camera, margin_px, check_target=check_target, progress=progress)
    truth = backend.true_camera_poses() if isinstance(backend, KnowsCameraPoses) else None
    results = []
    for camera in cell.cameras:
        fit, cell_from_camera = fit_joint(camera, views, mount, "k1")
        if fit.rms_px > MAX_RMS_PX:
            raise CellError(f"camera {camera.name}: the board's corners fit with {fit.rms_px:.2f} px RMS (at most "
                            f"{MAX_RMS_PX} px): is the board flat, mounted rigidly, and the definition the one printed?")
        results.append(_result(camera, cell, fit.intrinsics, cell_from_camera, fit.rms_px, fit.views, truth))
    return results


def _margin_px(camera: CameraConfig, cell: CellConfig, search_mm: float) -> int:
    """The readout window's margin: `search_mm` around where the nominal calibration puts the board."""
    depth = float(np.linalg.norm(np.asarray(cell.board.position_mm) * MM - camera.extrinsics.cell_from_camera().position))
    return int(math.ceil(search_mm * MM * camera.intrinsics.fx / depth))


def _result(camera: CameraConfig, cell: CellConfig, intrinsics: Intrinsics, cell_from_camera: Pose, rms_px: float, views: int,
            truth: dict[str, Pose] | None) -> CameraResult:
    """What a calibration means for the nominal hole in this camera (and, where known, against the truth)."""
    hole = np.asarray(cell.board.position_mm) * MM
    calibrated = camera.model_copy(update={"intrinsics": intrinsics, "extrinsics": extrinsics_of(cell_from_camera)})
    new_uv, depth = project(calibrated, hole)
    old_uv, _ = project(camera, hole)
    result = CameraResult(camera.name, intrinsics, cell_from_camera, rms_px, views, float(np.linalg.norm(new_uv - old_uv)),
                          rms_px / (intrinsics.fx * MM / depth))
    if truth is None:
        return result
    true_uv, _ = project(camera.model_copy(update={"extrinsics": extrinsics_of(truth[camera.name])}), hole)
    return dataclasses.replace(result, truth_error=pose_error(cell_from_camera, truth[camera.name]),
                               truth_hole_px=float(np.linalg.norm(new_uv - true_uv)),
                               nominal_truth_hole_px=float(np.linalg.norm(old_uv - true_uv)))


def extrinsics_of(cell_from_camera: Pose) -> Extrinsics:
    q = matrix_to_quaternion_wxyz(cell_from_camera.rotation)
    p = cell_from_camera.position / MM
    return Extrinsics(position_mm=(float(p[0]), float(p[1]), float(p[2])),
                      quaternion_wxyz=(float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def check_in_workspace(cell: CellConfig) -> Callable[[Pose], None]:
    """A view's TCP target inside the cell's workspace box and reach, or CellError before any move."""

    def check(target: Pose) -> None:
        why = cell.workspace.outside(target.position / MM)
        if why is not None:
            raise CellError(f"calibration view at {np.round(target.position / MM, 1).tolist()} mm: {why}")

    return check


def calibrated_cell_yaml(cell_path: Path, results: list[CameraResult], cell: CellConfig, target: Path) -> str:
    """A cell config, to be written at `target`, that builds on `cell_path` with the calibrated cameras."""
    windows = {camera.name: camera.window_px for camera in cell.cameras}
    cameras = []
    for result in results:
        i, e = result.intrinsics, extrinsics_of(result.cell_from_camera)
        cameras.append({
            "name": result.name,
            "intrinsics": {"width": i.width, "height": i.height, "fx": round(i.fx, 3), "fy": round(i.fy, 3),
                           "cx": round(i.cx, 3), "cy": round(i.cy, 3), "distortion": [round(v, 6) for v in i.distortion]},
            "extrinsics": {"position_mm": [round(v, 4) for v in e.position_mm], "quaternion_wxyz": [round(v, 7) for v in e.quaternion_wxyz]},
            "window_px": windows[result.name],
        })
    header = (f"# Written by `cell calibrate {cell_path.name}`: the cameras as calibrated, over {cell_path.name}.\n"
              + "".join(f"# {r.name}: {r.views} views, corner RMS {r.rms_px:.3f} px, the nominal hole moved {r.hole_shift_px:.1f} px\n" for r in results))
    here = target.resolve().parent
    data: dict[str, Any] = {"extends": os.path.relpath(cell_path.resolve(), here), "cameras": cameras}
    recipes = cell.backend.get("board_recipes") if isinstance(cell.backend, dict) else None
    if recipes and here != cell_path.resolve().parent:
        # a cell's relative paths resolve from the file given to --cell: re-base them on this one
        data["backend"] = {"board_recipes": [os.path.relpath((cell_path.resolve().parent / str(r)).resolve(), here) for r in recipes]}
    return header + yaml.safe_dump(data, sort_keys=False)


class TouchedBoard(StrictModel):
    """A board lying in the cell, located by touching it with the TCP (positions read from the
    pendant, mm, base frame): its origin corner, a point along its x edge, a point along its y edge."""

    origin_mm: tuple[float, float, float]
    x_edge_mm: tuple[float, float, float]
    y_edge_mm: tuple[float, float, float]

    def cell_from_board(self) -> Pose:
        origin = np.asarray(self.origin_mm, dtype=float) * MM
        along_x = np.asarray(self.x_edge_mm, dtype=float) * MM - origin
        along_y = np.asarray(self.y_edge_mm, dtype=float) * MM - origin
        if np.linalg.norm(along_x) < 5 * MM or np.linalg.norm(along_y) < 5 * MM:
            raise CellError("touched points: the x and y edge points must be at least 5 mm from the origin corner")
        x = along_x / np.linalg.norm(along_x)
        y = along_y - x * float(x @ along_y)
        if np.linalg.norm(y) < 0.5 * np.linalg.norm(along_y):
            raise CellError("touched points: the x and y edges are not at right angles (more than 30 deg off)")
        y = y / np.linalg.norm(y)
        return Pose(origin, np.stack([x, y, np.cross(x, y)], axis=1))


def calibrate_placed(backend: CellBackend, cell: CellConfig, spec: CharucoBoardSpec, touched: TouchedBoard,
                     search_mm: float = 12.0) -> list[CameraResult]:
    """Each camera's pose from one view of a board lying where the TCP touched it (for a cell whose
    arm cannot hold one); the intrinsics are the cell config's (one view does not give them)."""
    cell_from_board = touched.cell_from_board()
    frames = backend.capture({camera.name: board_window(camera, spec, cell_from_board, _margin_px(camera, cell, search_mm))
                              for camera in cell.cameras})
    truth = backend.true_camera_poses() if isinstance(backend, KnowsCameraPoses) else None
    results = []
    for camera in cell.cameras:
        frame = frames[camera.name]
        found = detect_board(spec, frame.image)
        if found is None or len(found) < MIN_PLACED_CORNERS:
            raise CellError(f"camera {camera.name}: the placed board was not found ({0 if found is None else len(found)} corners, "
                            f"{MIN_PLACED_CORNERS} needed); is it where the touched points say, and is the definition the one printed?")
        image_points = found.image_points + np.array([frame.window.x0, frame.window.y0], dtype=float)
        points = np.array([cell_from_board.apply(p) for p in found.object_points])
        cell_from_camera, rms = _pnp(camera.name, points, image_points, camera.intrinsics)
        if rms > MAX_RMS_PX:
            raise CellError(f"camera {camera.name}: the placed board's corners fit with {rms:.2f} px RMS (at most {MAX_RMS_PX} px)")
        results.append(_result(camera, cell, camera.intrinsics, cell_from_camera, rms, 1, truth))
    return results
