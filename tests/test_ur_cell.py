"""The UR backend through the real ur_rtde client against the loopback controller (tests/loopback)."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from cell.running.backends import create_backend
from core.cell_config import load_cell_config
from core.errors import BackendError
from core.plan import plan_for
from core.recipe import load_recipe
from tests.conftest import COMPONENTS, ROOT, shipped_cell_data, wait_for
from tests.loopback import LoopbackController
from tests.loopback.world import DEFAULT_HOLE_OFFSET_MM, world_for
from ur.arm import ArmFault, MotionStopped
from ur.backend import URBackend

pytest.importorskip("rtde_control")

UR_CELL = ROOT / "configs" / "cells" / "ur.yaml"
LED = COMPONENTS / "led.yaml"
HOLE_OFFSET_MM = DEFAULT_HOLE_OFFSET_MM  # where the hole really is, relative to the nominal one


def loopback_world(cell_path: Path, time_scale: float = 8.0) -> dict[str, Any]:
    return world_for(LED, cell_path, HOLE_OFFSET_MM, time_scale)


@pytest.fixture
def ur_cell(tmp_path: Path) -> Callable[..., Path]:
    """A copy of configs/cells/ur.yaml pointed at a loopback address, cameras replaying image files."""

    def write(host: str, robot: dict[str, Any] | None = None) -> Path:
        data = shipped_cell_data(UR_CELL)
        data["backend"]["robot"].update({"host": host, **(robot or {})})
        for camera in data["cameras"]:
            size = (camera["intrinsics"]["height"], camera["intrinsics"]["width"], 3)
            image = np.full(size, 40, np.uint8)
            cv2.circle(image, (size[1] // 2, size[0] // 2), 60, (0, 160, 200), -1)
            cv2.imwrite(str(tmp_path / f"{camera['name']}-0.png"), image)
            data["backend"]["cameras"][camera["name"]] = {"source": str(tmp_path / f"{camera['name']}-*.png")}
        path = tmp_path / "ur.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


@pytest.fixture
def connected(ur_cell: Callable[..., Path]) -> Iterator[tuple[URBackend, LoopbackController]]:
    cell_path = ur_cell("127.78.0.5")
    recipe = load_recipe(LED)
    with LoopbackController("127.78.0.5", loopback_world(cell_path, time_scale=1.0)) as ctl:
        cell = load_cell_config(cell_path)
        backend = create_backend(cell, cell_path, {LED: recipe}, np.random.default_rng(0))
        assert isinstance(backend, URBackend)
        backend.connect()
        try:
            yield backend, ctl
        finally:
            backend.disconnect()


def run_cell(cell_path: Path, workspace: Path, *extra: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell_path), "--workspace", str(workspace), *extra])
    return result.exit_code, result.output


def summary_of(workspace: Path) -> dict[str, Any]:
    runs = sorted((workspace / "led" / "runs").iterdir())
    return json.loads((runs[-1] / "summary.json").read_text())


@pytest.mark.timeout(120, method="thread")
def test_cell_run_inserts_by_spiral_search_through_ur_rtde(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.0.1")
    with LoopbackController("127.78.0.1", loopback_world(cell_path)):
        code, output = run_cell(cell_path, tmp_path / "ws", "--insertions", "2", "--no-learning", "--no-snapshots")
    assert code == 0, output
    summary = summary_of(tmp_path / "ws")
    assert summary["backend"] == "ur" and summary["complete"]
    for record in summary["records"]:
        assert record["success"] and record["attempts"] > 1, "the hole is off by 0.25 mm: the spiral must search"
        offset = np.hypot(*HOLE_OFFSET_MM)
        assert abs(record["retrospective_error_mm"] - offset) < recipe_clearance_mm() + 0.01
        assert record["true_initial_error_mm"] is None, "a real cell has no hidden truth"


@pytest.mark.slow
@pytest.mark.timeout(120, method="thread")
def test_a_gripper_whose_status_lags_by_50_ms_still_grasps_and_inserts(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.0.9")
    world = {**loopback_world(cell_path), "gripper_status_lag_s": 0.05}
    with LoopbackController("127.78.0.9", world):
        code, output = run_cell(cell_path, tmp_path / "ws", "--insertions", "2", "--no-learning", "--no-snapshots")
    assert code == 0, output
    records = summary_of(tmp_path / "ws")["records"]
    assert [r["success"] for r in records] == [True, True], [r["failure_reason"] for r in records]


def recipe_clearance_mm() -> float:
    return load_recipe(LED).insertion_tolerance_mm / 2


@pytest.mark.timeout(60, method="thread")
def test_nothing_answering_fails_within_the_timeout_in_one_line(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    import socket

    server = socket.socket()
    server.bind(("127.78.0.2", 30004))
    server.listen()  # accepts, never answers
    try:
        started = time.monotonic()
        code, output = run_cell(ur_cell("127.78.0.2", {"connect_timeout_s": 1.0}), tmp_path / "ws", "--insertions", "1")
    finally:
        server.close()
    assert code == 2 and "127.78.0.2:30004 (RTDE): no answer within 1.0 s" in output and "Traceback" not in output
    assert time.monotonic() - started < 10


@pytest.mark.timeout(60, method="thread")
@pytest.mark.slow
def test_grasp_reports_a_part_only_at_the_feeder(connected: tuple[URBackend, LoopbackController]) -> None:
    backend, _ = connected
    plan = plan_for(load_recipe(LED), load_cell_config(UR_CELL))
    backend.move_linear(plan.above_hole)
    assert not backend.gripper_close(), "nothing to grasp above the board"
    backend.gripper_open()
    backend.move_linear(plan.feeder_approach)
    backend.move_linear(plan.feeder_pick, fine=True)
    assert backend.gripper_close()


class Observer:
    """A second RTDE client that watches the arm while the backend moves it on another thread."""

    def __init__(self, host: str) -> None:
        import rtde_receive

        self.receive = rtde_receive.RTDEReceiveInterface(host)

    def position(self) -> np.ndarray:
        return np.asarray(self.receive.getActualTCPPose()[:3])

    def at_rest(self) -> bool:
        return float(np.linalg.norm(self.receive.getActualTCPSpeed()[:3])) == 0.0

    def close(self) -> None:
        self.receive.disconnect()


@pytest.fixture
def observer(connected: tuple[URBackend, LoopbackController]) -> Iterator[Observer]:
    watcher = Observer(connected[1].host)
    yield watcher
    watcher.close()


@pytest.mark.timeout(60, method="thread")
def test_a_protective_stop_fails_the_move_and_is_reported(
    connected: tuple[URBackend, LoopbackController], observer: Observer
) -> None:
    backend, ctl = connected
    plan = plan_for(load_recipe(LED), load_cell_config(UR_CELL))
    far = plan.reject.with_position(plan.reject.position + np.array([0.0, 0.0, 0.05]))
    start = observer.position()
    with ThreadPoolExecutor(max_workers=1) as pool:
        move = pool.submit(backend.move_linear, far)
        assert wait_for(lambda: float(np.linalg.norm(observer.position() - start)) > 0.002), "the arm never started moving"
        assert not move.done()
        ctl.protective_stop()
        with pytest.raises(ArmFault, match="protective stop"):
            move.result(timeout=10)
    assert backend.fault() is not None and "protective stop" in backend.fault()


@pytest.mark.timeout(60, method="thread")
def test_a_stop_request_halts_the_arm_short_of_its_target(
    connected: tuple[URBackend, LoopbackController], observer: Observer
) -> None:
    backend, _ = connected
    start = backend.tcp_pose()
    target = start.with_position(start.position + np.array([0.0, 0.0, 0.08]))
    with ThreadPoolExecutor(max_workers=1) as pool:
        move = pool.submit(backend.move_linear, target)
        assert wait_for(lambda: observer.position()[2] > start.position[2] + 0.002), "the arm never started moving"
        backend.stop()
        with pytest.raises(MotionStopped):
            move.result(timeout=10)
    assert wait_for(observer.at_rest), "the arm came to rest"
    assert observer.position()[2] < target.position[2] - 0.005 and backend.fault() is None


@pytest.mark.slow  # 5 s with its controller
@pytest.mark.timeout(60, method="thread")
def test_the_force_limit_stops_and_fails(ur_cell: Callable[..., Path]) -> None:
    cell_path = ur_cell("127.78.0.6", {"max_force_n": 3.0})
    recipe = load_recipe(LED)
    with LoopbackController("127.78.0.6", loopback_world(cell_path)):
        cell = load_cell_config(cell_path)
        backend = create_backend(cell, cell_path, {LED: recipe}, np.random.default_rng(0))
        backend.connect()
        try:
            plan = plan_for(recipe, cell)
            backend.move_linear(plan.hover)
            with pytest.raises(ArmFault, match="force"):
                plan.attempt_at(backend, plan.hover)  # the nominal hole is off: the pins meet the board
        finally:
            backend.disconnect()


@pytest.mark.timeout(90, method="thread")
@pytest.mark.slow
def test_the_controller_dying_mid_run_stops_the_run_and_keeps_its_records(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.0.7")
    with LoopbackController("127.78.0.7", loopback_world(cell_path), die_after_moves=40):
        code, output = run_cell(cell_path, tmp_path / "ws", "--insertions", "5", "--no-learning", "--no-snapshots")
    assert code == 2 and "connection lost" in output and "Traceback" not in output
    summary = summary_of(tmp_path / "ws")
    assert "connection lost" in summary["fault"] and not summary["complete"]
    assert len(summary["records"]) < 5 and not summary["records"][-1]["success"]


def test_connect_errors_name_the_controller(ur_cell: Callable[..., Path]) -> None:
    cell_path = ur_cell("127.78.0.9")
    cell = load_cell_config(cell_path)
    backend = create_backend(cell, cell_path, {LED: load_recipe(LED)}, np.random.default_rng(0))
    with pytest.raises(BackendError, match="127.78.0.9:30004: connection refused"):
        backend.connect()


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_fault_during_collection_keeps_every_committed_insertion(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.0.8")
    workspace = tmp_path / "ws"
    with LoopbackController("127.78.0.8", loopback_world(cell_path), die_after_moves=300):
        code, output = run_cell(cell_path, workspace, "--insertions", "3", "--no-snapshots")
    assert code == 2 and "connection lost" in output
    from core.dataset import Dataset

    dataset = Dataset(workspace / "led" / "dataset").open()
    assert dataset.insertion_ids() == [0], "the insertion collected before the fault is kept, the torn one is not"
    assert len(dataset.samples()) == 200
    assert summary_of(workspace)["records"][0]["collected_insertion"] == 0


@pytest.mark.timeout(240, method="thread")
@pytest.mark.slow
def test_fit_time_model_reads_a_servoed_run_on_the_ur_backend(
    ur_cell: Callable[..., Path], tmp_path: Path, trained_led: tuple[Path, Path], write_cell: Callable[..., Path]
) -> None:
    """A real backend's records carry the same split as the sim's: the twin can be fitted to them."""
    import shutil

    from cell.running.backends import backend_settings
    from tests.conftest import SIM_CELL, cell_command, deep_update

    recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    # the replayed stills mean nothing to the model: let its corrections through, and keep the spiral short
    data = deep_update(yaml.safe_load(recipe.read_text()), {"servo": {"max_correction_mm": 4.0}, "spiral": {"search_radius_mm": 0.3}})
    servoed = tmp_path / "led.yaml"
    servoed.write_text(yaml.safe_dump(data, sort_keys=False))
    cell_path = ur_cell("127.78.0.10")
    with LoopbackController("127.78.0.10", loopback_world(cell_path, time_scale=1.0)):
        result = CliRunner().invoke(app, ["run", str(servoed), "--cell", str(cell_path), "--workspace", str(workspace),
                                          "--insertions", "1", "--no-snapshots"])
    assert result.exit_code == 0, result.output
    run_dir = sorted((workspace / "led" / "runs").iterdir())[-1]
    record = json.loads((run_dir / "summary.json").read_text())["records"][0]
    iterations = record["servo_iterations"]
    assert iterations and all(i["move_s"] > 0 and set(i["cameras"]) == {"cam_left", "cam_right"} for i in iterations)
    for i in iterations:
        left, right = i["cameras"]["cam_left"], i["cameras"]["cam_right"]
        assert max(left["exposed_s"], right["exposed_s"]) < min(left["received_s"], right["received_s"]), "both grabs started at once"
    fitted = tmp_path / "fitted.yaml"
    output = cell_command("fit-time-model", str(run_dir), "--cell", str(SIM_CELL), "--out", str(fitted))["output"]
    profile = yaml.safe_load(fitted.read_text())["backend"]["time_model"]
    assert yaml.safe_load(fitted.read_text())["camera_capture"] == "together"
    assert profile["trigger"] in ("software", "hardware") and "unexplained" in output
    assert profile["command_latency_s"] >= 0 and all(c["exposure_s"] >= 0 for c in profile["cameras"].values())
    twin = write_cell({"extends": [str(SIM_CELL), str(SIM_CELL.parent / "profiles" / "paper.yaml"), str(fitted)]}, "twin.yaml")
    assert backend_settings(load_cell_config(twin), twin).time_model.trigger == profile["trigger"]  # type: ignore[attr-defined]


@pytest.mark.timeout(60, method="thread")
def test_the_arms_pose_stream_is_put_on_the_cameras_clock(connected: tuple[URBackend, LoopbackController]) -> None:
    """The controller stamps its states on its own clock; the backend maps them onto the host's,
    where the frames are stamped, and gives the pose at any recent instant of the cell's clock."""
    backend, ctl = connected
    assert ctl.clock_origin_s is not None
    time.sleep(1.0)  # a second of states to take the fastest arrival from
    offset = backend._arm.clock_offset_s()
    assert offset is not None
    # a state arrives after it was stamped: the estimate can only be late, by the fastest arrival's delay
    assert -0.0005 < offset - ctl.clock_origin_s < 0.005, f"offset off the controller's clock origin by {1e3 * (offset - ctl.clock_origin_s):.2f} ms"
    start = backend.tcp_pose()
    target = start.with_position(start.position + np.array([0.010, 0.0, 0.0]))
    backend.start_move_linear(target, fine=True)
    seen = []
    while float(np.linalg.norm(backend.tcp_pose().position - start.position)) < 0.008:
        seen.append(backend.now())
        time.sleep(0.01)
    backend.wait_for_motion()
    assert float(np.linalg.norm(backend.tcp_pose().position - target.position)) < 1e-4
    assert len(seen) >= 5, f"the move took long enough to look at ({len(seen)} looks)"
    along = [float(np.dot(backend.tcp_pose_at(t).position - start.position, [1.0, 0.0, 0.0])) for t in seen]
    assert all(b >= a for a, b in zip(along, along[1:], strict=False)) and -1e-6 <= along[0] < along[-1] < 0.010, along
    for t, x in zip(seen[1:], along[1:], strict=True):  # on the line it was commanded along
        assert np.allclose(backend.tcp_pose_at(t).position, start.position + np.array([x, 0.0, 0.0]), atol=1e-6)
    with pytest.raises(BackendError, match="no pose"):
        backend.tcp_pose_at(backend.now() - 60.0)


@pytest.mark.timeout(240, method="thread")
@pytest.mark.slow
def test_continuous_servoing_on_the_ur_backend_captures_while_the_arm_moves(
    ur_cell: Callable[..., Path], tmp_path: Path, trained_led: tuple[Path, Path],
) -> None:
    import shutil

    from tests.conftest import deep_update

    recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    # the replayed stills mean nothing to the model: let its corrections through, keep the spiral short
    changes = {"servo": {"max_correction_mm": 4.0, "mode": "continuous", "stop_sigmas": None}, "spiral": {"search_radius_mm": 0.3}}
    continuous = tmp_path / "led.yaml"
    continuous.write_text(yaml.safe_dump(deep_update(yaml.safe_load(recipe.read_text()), changes), sort_keys=False))
    cell_path = ur_cell("127.78.0.11")
    with LoopbackController("127.78.0.11", loopback_world(cell_path, time_scale=1.0)):
        result = CliRunner().invoke(app, ["run", str(continuous), "--cell", str(cell_path), "--workspace", str(workspace),
                                          "--insertions", "1", "--no-snapshots"])
    assert result.exit_code == 0, result.output
    run_dir = sorted((workspace / "led" / "runs").iterdir())[-1]
    record = json.loads((run_dir / "summary.json").read_text())["records"][0]
    iterations = record["servo_iterations"]
    assert [i["while_moving"] for i in iterations] == [False, True, True]
    assert iterations[-1]["arrive_s"] > 0, "waited for the arm to arrive after the last capture"  # (the stills mean nothing: no insertion expected)
    for i in iterations[1:]:
        exposed = np.asarray(i["cameras"]["cam_left"]["tcp_at_exposure_mm"])
        assert np.allclose(i["tcp_after_mm"], exposed + np.asarray(i["correction_mm"]), atol=2e-5), "applied to the pose at the exposure"


@pytest.mark.slow  # 30 s of guarded moves in real time against the loopback controller
@pytest.mark.timeout(240, method="thread")
@pytest.mark.parametrize("stiffness_n_per_mm", [200.0, 1000.0])
def test_a_stiff_fixture_is_probed_without_a_force_fault(ur_cell: Callable[..., Path], tmp_path: Path, stiffness_n_per_mm: float) -> None:
    """The host sees the force a poll late and the arm brakes over a distance: against a stiff stack
    the descent through the contact band slows so that a stub's peak stays within the margin. The
    loopback runs 8x faster than the wall clock, so the host's detection takes 8x as long in its time;
    20 ms of wall time is what the host takes to see the force and stop on a loaded 2-core machine."""
    time_scale = 8.0
    cell_path = ur_cell("127.78.0.9", {"contact_detect_s": 0.02 * time_scale})
    world = world_for(LED, cell_path, HOLE_OFFSET_MM, time_scale, stiffness_n_per_mm=stiffness_n_per_mm)
    with LoopbackController("127.78.0.9", world):
        code, output = run_cell(cell_path, tmp_path / "ws", "--insertions", "2", "--no-learning", "--no-snapshots")
    assert code == 0, output
    summary = summary_of(tmp_path / "ws")
    threshold = load_recipe(LED).spiral.force_threshold_n
    limit = load_cell_config(cell_path).backend["robot"]["max_force_n"]
    for record in summary["records"]:
        assert record["success"] and record["attempts"] > 1, "the hole is off: the spiral stubs before it inserts"
        # at the approach's 10 mm/s the host's 64 ms would let the stack build up some 640 N
        assert threshold < record["probe_peak_force_n"] < limit, record["probe_forces_n"]


@pytest.mark.timeout(60, method="thread")
def test_a_joint_move_on_the_ur_backend_arcs_through_the_ur5es_kinematics_to_its_target(
    connected: tuple[URBackend, LoopbackController], observer: Observer
) -> None:
    backend, _ = connected
    plan = plan_for(load_recipe(LED), load_cell_config(UR_CELL))
    backend.move_linear(plan.feeder_approach)
    start, end = plan.feeder_approach.position, plan.above_hole.position
    heights = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        move = pool.submit(backend.move_joint, plan.above_hole)
        while not move.done():
            heights.append(float(observer.position()[2]))
            time.sleep(0.005)
        move.result()
    assert np.linalg.norm(backend.tcp_pose().position - end) < 1e-4
    assert max(heights) > max(start[2], end[2]) + 0.005, "a moveJ's TCP arcs; a line between the poses would not rise"


@pytest.mark.slow  # 6 s with its controller
def test_a_joint_move_whose_arc_leaves_the_workspace_is_refused_before_anything_is_sent(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.0.9")
    data = yaml.safe_load(cell_path.read_text())
    data["workspace"]["max_mm"] = [650.0, 250.0, 80.0]  # both ends 60 mm up; the arc between them rises above 80 mm
    cell_path.write_text(yaml.safe_dump(data, sort_keys=False))
    cell = load_cell_config(cell_path)
    log = tmp_path / "ctl"

    def moves_received() -> int:
        path = log / "controller.log"
        return len(re.findall(r"move \d+: move", path.read_text())) if path.exists() else 0

    with LoopbackController("127.78.0.9", loopback_world(cell_path, time_scale=1.0), log_dir=log):
        backend = create_backend(cell, cell_path, {LED: load_recipe(LED)}, np.random.default_rng(0))
        assert isinstance(backend, URBackend)
        backend.connect()
        try:
            start = backend.tcp_pose().with_position(np.array([0.2, 0.2, 0.06]))
            backend.move_linear(start)
            assert wait_for(lambda: moves_received() >= 1, timeout_s=5)
            moved = moves_received()
            with pytest.raises(BackendError, match="its path passes"):
                backend.move_joint(start.with_position(np.array([0.55, -0.15, 0.06])))
            backend.move_linear(start.with_position(np.array([0.2, 0.2, 0.07])))  # the next move the controller logs
            assert wait_for(lambda: moves_received() > moved, timeout_s=5)
            assert moves_received() == moved + 1, "the refused joint move reached the controller"
        finally:
            backend.disconnect()


@pytest.mark.timeout(60, method="thread")
def test_a_blended_corner_is_sent_as_one_path_and_the_arm_cuts_it_within_the_radius(
    connected: tuple[URBackend, LoopbackController], observer: Observer, tmp_path: Path
) -> None:
    backend, ctl = connected
    moves_logged = _moves_logged(ctl)
    plan = plan_for(load_recipe(LED), load_cell_config(UR_CELL))
    radius = 0.01
    low = plan.above_hole.with_position(plan.above_hole.position + np.array([-0.1, 0.0, 0.0]))
    corner, end = plan.above_hole, plan.above_hole.with_position(plan.above_hole.position - np.array([0.0, 0.0, 0.02]))
    backend.move_linear(low)
    moves = len(moves_logged())
    backend.move_linear(corner, blend_m=radius)
    assert len(moves_logged()) == moves, "a blended move waits for the one it blends into"
    assert np.linalg.norm(observer.position() - low.position) < 1e-4
    path = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        move = pool.submit(backend.move_linear, end)
        while not move.done():
            path.append(observer.position())
            time.sleep(0.002)
        move.result()
    assert wait_for(lambda: len(moves_logged()) > moves, timeout_s=5)
    assert len(moves_logged()) == moves + 1 and "movePath of 2 (movel movel)" in moves_logged()[-1], moves_logged()[moves:]
    assert np.linalg.norm(backend.tcp_pose().position - end.position) < 1e-4
    nearest = min(float(np.linalg.norm(point - corner.position)) for point in path)
    assert 0.002 < nearest < radius, f"the arm passed {nearest * 1000:.2f} mm from the corner"


def test_a_blend_whose_ball_leaves_the_workspace_is_refused_before_anything_is_sent(
    connected: tuple[URBackend, LoopbackController]
) -> None:
    backend, ctl = connected
    moves_logged = _moves_logged(ctl)
    plan = plan_for(load_recipe(LED), load_cell_config(UR_CELL))
    top = load_cell_config(UR_CELL).workspace.max_mm[2] * 1e-3
    corner = plan.above_hole.with_position(np.array([plan.above_hole.position[0], plan.above_hole.position[1], top - 0.005]))
    backend.move_linear(plan.above_hole)
    assert wait_for(lambda: len(moves_logged()) >= 1, timeout_s=5)
    moves = len(moves_logged())
    backend.move_linear(corner, blend_m=0.02)
    with pytest.raises(BackendError, match="outside the cell's workspace box"):
        backend.move_linear(plan.above_hole)
    # the move before the refused one runs alone and stops at its target, as the tree was told it would
    assert np.linalg.norm(backend.tcp_pose().position - corner.position) < 1e-4
    assert len(moves_logged()) == moves + 1 and "moveL to" in moves_logged()[-1], moves_logged()[moves:]


def _moves_logged(ctl: LoopbackController) -> Callable[[], list[str]]:
    def moves() -> list[str]:
        return re.findall(r"move \d+: .*", ctl.log_path.read_text()) if ctl.log_path.exists() else []

    return moves


@pytest.mark.slow  # 6 s with its controller
@pytest.mark.timeout(60, method="thread")
def test_the_fingers_open_to_a_commissioned_width_and_an_empty_gripper_opens_while_the_arm_moves_on(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    from ur.robotiq import OBJECT_MOVING, RobotiqGripper

    cell_path = ur_cell("127.78.0.11")
    data = yaml.safe_load(cell_path.read_text())
    data["backend"]["gripper"]["width_map"] = [[0, 85.0], [227, 0.0]]
    cell_path.write_text(yaml.safe_dump(data, sort_keys=False))
    cell = load_cell_config(cell_path)
    with LoopbackController("127.78.0.11", loopback_world(cell_path, time_scale=1.0)):
        backend = create_backend(cell, cell_path, {LED: load_recipe(LED)}, np.random.default_rng(0))
        assert isinstance(backend, URBackend)
        watcher = RobotiqGripper("127.78.0.11", 63352, 2.0)
        backend.connect()
        watcher.connect()
        try:
            backend.gripper_open()  # fully, and waits: the gripper may have held something
            assert watcher.get("POS") == 0 and watcher.get("OBJ") != OBJECT_MOVING
            backend.gripper_close()  # on nothing: shut
            backend.gripper_open(0.014)
            wanted = round(227 * (85.0 - 14.0) / 85.0)
            assert watcher.get("PRE") == wanted
            assert watcher.get("OBJ") == OBJECT_MOVING, "an empty gripper's opening did not run while the cell went on"
            assert wait_for(lambda: watcher.get("OBJ") != OBJECT_MOVING, timeout_s=5)
            assert abs(watcher.get("POS") - wanted) <= 1
        finally:
            watcher.disconnect()
            backend.disconnect()


def test_a_line_from_rest_is_sent_at_the_acceleration_the_joints_allow_along_it(
    connected: tuple[URBackend, LoopbackController]
) -> None:
    from core.geometry import MM
    from core.ur_kinematics import ArmModel, line_rates

    backend, ctl = connected
    moves_logged = _moves_logged(ctl)
    cell = load_cell_config(UR_CELL)
    plan = plan_for(load_recipe(LED), cell)
    backend.move_linear(plan.feeder_approach)
    assert wait_for(lambda: len(moves_logged()) >= 1, timeout_s=5)
    moves = len(moves_logged())
    backend.move_linear(plan.feeder_pick)  # a descent: the shoulder sets its acceleration, well above movel's default
    assert wait_for(lambda: len(moves_logged()) > moves, timeout_s=5)
    sent = float(re.search(r" a=([0-9.]+)", moves_logged()[-1]).group(1))  # type: ignore[union-attr]
    arm = ArmModel(tuple(float(v) * MM for v in cell.workspace.robot_base_mm), cell.motion.tool_length_mm * MM)  # type: ignore[arg-type]
    _, expected = line_rates(arm, cell.motion, plan.feeder_approach, plan.feeder_pick, fine=False)
    assert cell.motion.linear_acceleration == "joint_limits"
    assert sent == pytest.approx(expected, rel=1e-3) and sent > 1.2 * cell.motion.acceleration_mm_s2 * 1e-3


@pytest.mark.timeout(60, method="thread")
def test_a_sweep_is_sent_at_the_speed_it_asks_and_takes_over_the_moving_arm(
    connected: tuple[URBackend, LoopbackController]
) -> None:
    """Collection in motion commands each leg slower than the fine speed, while the arm still moves."""
    backend, ctl = connected
    moves_logged = _moves_logged(ctl)
    cell = load_cell_config(UR_CELL)
    plan = plan_for(load_recipe(LED), cell)
    backend.move_linear(plan.hover)
    assert wait_for(lambda: len(moves_logged()) >= 1, timeout_s=5)
    moves = len(moves_logged())
    for step in (1, 2):
        backend.start_move_linear(plan.hover.with_position(plan.hover.position + np.array([0.0004 * step, 0.0, 0.0])), fine=True,
                                  speed_m_s=0.0086)
    assert wait_for(lambda: len(moves_logged()) >= moves + 2, timeout_s=5)
    sent = [float(re.search(r" v=([0-9.e-]+)", line).group(1)) for line in moves_logged()[moves:]]  # type: ignore[union-attr]
    assert sent == pytest.approx([0.0086, 0.0086], rel=1e-3) and all(v < cell.motion.fine_speed_mm_s * 1e-3 for v in sent)
    backend.wait_for_motion()
    assert float(np.linalg.norm(backend.tcp_pose().position - plan.hover.position - np.array([0.0008, 0.0, 0.0]))) < 1e-4
