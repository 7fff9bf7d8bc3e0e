"""The UR backend without a controller: configuration, travel limits, bounded connects, cameras."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from cell.cli.main import app
from cell.running.backends import backend_settings, create_backend
from core.backend import PixelWindow
from core.cell_config import load_cell_config
from core.errors import BackendError, ConfigError
from core.geometry import MM, Pose
from core.plan import plan_for
from core.recipe import load_recipe
from tests.conftest import COMPONENTS, ROOT, shipped_cell_data
from ur.arm import pose_to_vector, probe_controller, vector_to_pose
from ur.cameras import OpenCVCamera
from ur.config import CameraSource

UR_CELL = ROOT / "configs" / "cells" / "ur.yaml"


@pytest.fixture
def write_ur_cell(tmp_path: Path) -> Callable[..., Path]:
    def write(host: str = "127.0.0.1", changes: dict | None = None) -> Path:
        import yaml

        data = shipped_cell_data(UR_CELL)
        data["backend"]["robot"]["host"] = host
        for name in ("cam_left", "cam_right"):
            data["backend"]["cameras"][name] = {"source": str(tmp_path / f"{name}-*.png")}
        for key, value in (changes or {}).items():
            data["backend"][key] = value
        path = tmp_path / "ur.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


@pytest.fixture
def silent_listener() -> Iterator[tuple[str, int]]:
    """Accepts connections on 30004 and never says a word."""
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.9", 30004))
    server.listen()
    accepted: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                accepted.append(server.accept()[0])
            except TimeoutError:
                continue

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield "127.0.0.9", 30004
    stop.set()
    thread.join()
    for connection in accepted:
        connection.close()
    server.close()


def test_the_shipped_ur_cell_validates() -> None:
    cell = load_cell_config(UR_CELL)
    settings = backend_settings(cell, UR_CELL)
    assert settings.robot.host and set(settings.cameras) == {"cam_left", "cam_right"}


def test_a_camera_without_a_source_is_named(write_ur_cell: Callable[..., Path]) -> None:
    path = write_ur_cell(changes={"cameras": {"cam_left": {"source": 0}}})
    cell = load_cell_config(path)
    with pytest.raises(ConfigError, match="cam_right"):
        create_backend(cell, path, {COMPONENTS / "led.yaml": load_recipe(COMPONENTS / "led.yaml")}, np.random.default_rng(0))


def test_a_gripper_width_map_maps_widths_to_positions_and_a_degenerate_one_is_named(write_ur_cell: Callable[..., Path]) -> None:
    path = write_ur_cell(changes={"gripper": {"port": 63352, "width_map": [[10, 80.0], [210, 0.0]]}})
    gripper = backend_settings(load_cell_config(path), path).gripper
    assert gripper.position_for(80.0) == 10 and gripper.position_for(0.0) == 210 and gripper.position_for(40.0) == 110
    assert gripper.position_for(120.0) == 0  # beyond the map: no further than the register allows
    path = write_ur_cell(changes={"gripper": {"port": 63352, "width_map": [[10, 80.0], [10, 0.0]]}})
    with pytest.raises(ConfigError, match=r"gripper\.width_map.*differ"):
        backend_settings(load_cell_config(path), path)


def test_connection_refused_is_one_line_and_fast(write_ur_cell: Callable[..., Path]) -> None:
    started = time.monotonic()
    cell = write_ur_cell("127.0.0.8")
    result = CliRunner().invoke(app, ["run", str(COMPONENTS / "led.yaml"), "--cell", str(cell), "--insertions", "1",
                                      "--workspace", str(cell.parent / "ws")])
    assert result.exit_code == 2, result.output
    assert "connection refused" in result.output and "Traceback" not in result.output
    assert time.monotonic() - started < 10


def test_a_silent_listener_times_out_instead_of_hanging(silent_listener: tuple[str, int]) -> None:
    started = time.monotonic()
    with pytest.raises(BackendError, match="no answer within 0.5 s"):
        probe_controller(silent_listener[0], timeout_s=0.5)
    assert time.monotonic() - started < 2.0


def test_moves_below_the_safe_plane_stay_near_a_hole_or_feeder(write_ur_cell: Callable[..., Path]) -> None:
    path = write_ur_cell()
    cell = load_cell_config(path)
    recipe = load_recipe(COMPONENTS / "led.yaml")
    backend = create_backend(cell, path, {COMPONENTS / "led.yaml": recipe}, np.random.default_rng(0))
    plan = plan_for(recipe, cell)
    far = plan.hover.with_position(plan.hover.position + plan.basis[0] * 6.0 * MM)  # 2 + 1.5 + 2 mm allowed
    with pytest.raises(BackendError, match="travel_limits"):
        backend.move_linear(far, fine=True)
    with pytest.raises(BackendError, match="travel_limits"):
        backend.attempt_insertion(far, plan.direction, plan.hover_clearance_m, plan.probe_depth_m, 5.0)


@pytest.mark.parametrize(("shift_mm", "why"), [((0.0, 0.0, 500.0), "outside the cell's workspace box"),
                                               ((0.0, 300.0, 0.0), "outside the cell's workspace box")])
def test_a_target_outside_the_workspace_is_refused_before_anything_is_sent(
    write_ur_cell: Callable[..., Path], shift_mm: tuple[float, float, float], why: str
) -> None:
    path = write_ur_cell()
    cell = load_cell_config(path)
    recipe = load_recipe(COMPONENTS / "led.yaml")
    backend = create_backend(cell, path, {COMPONENTS / "led.yaml": recipe}, np.random.default_rng(0))
    above = plan_for(recipe, cell).above_hole
    target = above.with_position(above.position + np.asarray(shift_mm) * MM)  # above the safe plane
    with pytest.raises(BackendError, match=why):
        backend.move_linear(target)  # not connected: a move that passed the check would fail with "not connected"
    with pytest.raises(BackendError, match="not connected"):
        backend.move_linear(above)


def test_beyond_the_robots_reach_is_refused(write_ur_cell: Callable[..., Path]) -> None:
    path = write_ur_cell()
    cell = load_cell_config(path).model_copy(update={"workspace": load_cell_config(path).workspace.model_copy(update={"reach_mm": 300.0})})
    recipe = load_recipe(COMPONENTS / "led.yaml")
    backend = create_backend(cell, path, {COMPONENTS / "led.yaml": recipe}, np.random.default_rng(0))
    with pytest.raises(BackendError, match="beyond its reach of 300 mm"):
        backend.move_linear(plan_for(recipe, cell).above_hole)


def test_pose_vectors_round_trip() -> None:
    pose = Pose.from_xyz_yaw((0.4, 0.018, 0.03), 0.3)
    flipped = Pose(pose.position, pose.rotation @ np.diag([1.0, -1.0, -1.0]))  # tool pointing down
    for original in (pose, flipped):
        back = vector_to_pose(pose_to_vector(original))
        assert np.allclose(back.position, original.position) and np.allclose(back.rotation, original.rotation, atol=1e-9)


def test_image_file_cameras_cut_the_window_and_check_the_resolution(tmp_path: Path) -> None:
    cell = load_cell_config(UR_CELL)
    calibration = cell.cameras[0]
    width, height = calibration.intrinsics.width, calibration.intrinsics.height
    image = np.zeros((height, width, 3), np.uint8)
    image[100:110, 200:210] = (0, 0, 255)  # red in BGR
    cv2.imwrite(str(tmp_path / "frame-0.png"), image)
    camera = OpenCVCamera(calibration, CameraSource(source=str(tmp_path / "frame-*.png")))
    camera.open()
    frame = camera.grab(PixelWindow(195, 95, 20, 20), lambda: 1.5)
    assert frame.image.shape == (20, 20, 3) and tuple(frame.image[10, 10]) == (255, 0, 0)  # RGB
    cv2.imwrite(str(tmp_path / "small-0.png"), image[:100, :100])
    small = OpenCVCamera(calibration, CameraSource(source=str(tmp_path / "small-*.png")))
    small.open()
    with pytest.raises(BackendError, match="recalibrate"):
        small.grab(PixelWindow(0, 0, 10, 10), lambda: 0.0)
    with pytest.raises(BackendError, match="no image files"):
        OpenCVCamera(calibration, CameraSource(source=str(tmp_path / "none-*.png"))).open()
