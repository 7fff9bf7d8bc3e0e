"""The simulated cell's clock and noise against their definitions: move and capture times, the
controller's own time, the arm's scatter and the sensor's noise (statistics over many draws)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from core.backend import PixelWindow
from core.backend_worker import BackendWorker
from core.geometry import MM
from core.ur_kinematics import line_rates
from sim.config import CameraTiming, SensorNoise, TimeModel
from sim.motion import trapezoid_time
from sim.noise import add_sensor_noise, expected_noise_variance_dn
from tests.sim_helpers import sim_backend


def test_a_move_costs_its_trapezoid_plus_command_latency_and_settling() -> None:
    sim, _, plan = sim_backend("led")
    tm, motion, arm = sim._settings.time_model, sim._cell.motion, sim._settings.arm
    sim.move_linear(plan.hover, fine=True)
    for distance_mm, fine in ((0.05, True), (0.6, True), (40.0, False)):
        here = sim.true_tcp_pose()
        target = here.with_position(here.position + plan.basis[0] * distance_mm * MM)
        before = sim.now()
        sim.move_linear(target, fine=fine)
        speed, accel = line_rates(sim._arm_model, motion, here, target, fine)  # a line's own, inside the joints' limits
        expected = tm.command_latency_s + trapezoid_time(distance_mm * MM, speed, accel) + tm.settle_s
        assert sim.now() - before == pytest.approx(expected, abs=1e-9)
        assert float(np.linalg.norm(sim.true_tcp_pose().position - target.position)) < 6 * arm.reached_std_m
    before, here = sim.now(), sim.true_tcp_pose()
    sim.move_linear(here)
    assert sim.now() - before == pytest.approx(tm.command_latency_s), "a move to where the arm is: the command only"


def test_readout_scales_with_the_window_and_transfer_with_its_bytes() -> None:
    camera = CameraTiming(exposure_s=0.01, line_time_s=14e-6, bytes_per_pixel=1.0, link_bytes_per_s=100e6, trigger_latency_s=0.001)
    full, half = camera.capture_s(320, 320), camera.capture_s(320, 160)
    assert full - half == pytest.approx(160 * 14e-6 + 320 * 160 / 100e6)
    assert full == pytest.approx(0.001 + 0.01 + 320 * 14e-6 + 320 * 320 / 100e6)


def test_one_after_another_adds_the_cameras_and_together_waits_for_the_slowest_trigger() -> None:
    fast, slow = CameraTiming(exposure_s=0.002, trigger_latency_s=0.001), CameraTiming(exposure_s=0.05, trigger_latency_s=0.001)
    windows = {"left": (320, 320), "right": (256, 256)}
    left, right = fast.capture_s(320, 320), slow.capture_s(256, 256)
    software = TimeModel(trigger="software", camera=fast, cameras={"right": slow})
    hardware = TimeModel(trigger="hardware", camera=fast, cameras={"right": slow})
    for model in (software, hardware):
        assert model.capture_s(windows, together=False) == pytest.approx(left + right)
        assert model.exposure_starts_s(windows, together=False) == pytest.approx({"left": 0.001, "right": left + 0.001})
    assert hardware.exposure_starts_s(windows, together=True) == pytest.approx({"left": 0.001, "right": 0.001})
    assert hardware.capture_s(windows) == pytest.approx(right)
    # one command per camera: the right camera's trigger goes out one latency after the left one's
    assert software.exposure_starts_s(windows, together=True) == pytest.approx({"left": 0.001, "right": 0.002})
    assert software.capture_s(windows) == pytest.approx(0.001 + right)


@pytest.mark.parametrize(("trigger", "capture"), [("software", "together"), ("hardware", "together"), ("software", "one_after_another")])
@pytest.mark.slow
def test_a_capture_waits_for_the_arm_to_rest_then_charges_its_trigger_and_capture_order(
    write_cell: Callable[..., Path], trigger: str, capture: str
) -> None:
    changes = {"camera_capture": capture,
               "backend": {"time_model": {"trigger": trigger, "capture_settle_s": 0.05, "charge_compute_time": False}}}
    sim, _, plan = sim_backend("led", write_cell(changes))
    sim.connect()
    windows = {"cam_left": PixelWindow(0, 0, 320, 320), "cam_right": PixelWindow(100, 50, 320, 200)}
    tm = sim._settings.time_model
    latency = tm.camera.trigger_latency_s
    sim.move_linear(plan.hover)
    moved_at = sim.now()
    frames = sim.capture(windows)
    left, right = (tm.camera_timing(name).capture_s(w.width, w.height) for name, w in windows.items())
    assert frames["cam_left"].timestamp_s == pytest.approx(moved_at + 0.05 + latency)
    assert frames["cam_left"].received_s == pytest.approx(moved_at + 0.05 + left)
    if capture == "one_after_another":
        assert frames["cam_right"].timestamp_s == pytest.approx(frames["cam_left"].timestamp_s + left)
        assert sim.now() == pytest.approx(moved_at + 0.05 + left + right)
    elif trigger == "hardware":
        assert frames["cam_right"].timestamp_s == pytest.approx(frames["cam_left"].timestamp_s)
        assert sim.now() == pytest.approx(moved_at + 0.05 + max(left, right))
    else:
        assert frames["cam_right"].timestamp_s == pytest.approx(frames["cam_left"].timestamp_s + latency)
        assert sim.now() == pytest.approx(moved_at + 0.05 + max(left, latency + right))
    assert sim.now() == pytest.approx(max(f.received_s for f in frames.values() if f.received_s is not None))
    at_rest = sim.now()
    sim.capture(windows)
    assert sim.now() - at_rest == pytest.approx(tm.capture_s({n: (w.width, w.height) for n, w in windows.items()}, capture == "together")), (
        "no second wait: the arm has not moved since"
    )


def test_the_controllers_own_time_is_charged_as_measured_and_a_deliberate_pause_is_not() -> None:
    sim, _, _ = sim_backend("led")
    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda _: None)
        before = worker.call(lambda b: b.now())
        thinking = time.monotonic()
        while time.monotonic() - thinking < 0.08:  # the controller busy between two jobs
            pass
        busy = time.monotonic() - thinking
        after = worker.call(lambda b: b.now())
        assert busy <= after - before <= busy + 0.02
        worker.pause(0.08)
        paused = worker.call(lambda b: b.now())
        assert paused - after < 0.02, "waiting for the wall clock on purpose is not the controller's time"
        before = sim.now()
        sim.account_compute(0.0123)
        assert sim.now() - before == pytest.approx(0.0123)
    finally:
        worker.shutdown()


def test_the_arm_scatters_with_its_iso_9283_repeatability_and_reports_its_pose_with_small_error() -> None:
    sim, _, plan = sim_backend("led")
    arm = sim._settings.arm
    target, away = plan.hover, plan.hover.with_position(plan.hover.position + np.array([0.0, 0.0, 0.01]))
    reached, reported_errors = [], []
    for _ in range(3000):
        sim.move_linear(away, fine=True)
        sim.move_linear(target, fine=True)
        actual = sim.true_tcp_pose().position
        reached.append(actual)
        reported_errors.append(sim.tcp_pose().position - actual)
    points = np.asarray(reached)
    distances = np.linalg.norm(points - points.mean(axis=0), axis=1)
    repeatability_mm = float(distances.mean() + 3 * distances.std()) / MM  # ISO 9283 RP
    assert repeatability_mm == pytest.approx(arm.repeatability_mm, rel=0.1)
    assert float(np.std(np.asarray(reported_errors))) / MM == pytest.approx(arm.reported_pose_std_mm, rel=0.1)


@pytest.mark.parametrize("gain_db", [0.0, 12.0])
def test_sensor_noise_has_the_variance_of_shot_read_and_quantisation_noise(gain_db: float) -> None:
    sensor = SensorNoise(gain_db=gain_db)
    rng = np.random.default_rng(3)
    for level in (30, 120, 200):
        flat = np.full((200, 200, 3), level, dtype=np.uint8)
        noisy = add_sensor_noise(flat, sensor, rng).astype(np.float64)
        assert noisy.mean() == pytest.approx(level, abs=0.1)
        assert noisy.var() == pytest.approx(expected_noise_variance_dn(level, sensor), rel=0.1)
    assert np.array_equal(add_sensor_noise(flat, SensorNoise(enabled=False), rng), flat)


@pytest.mark.slow
def test_rendered_frames_carry_the_sensor_noise(write_cell: Callable[..., Path]) -> None:
    sim, _, plan = sim_backend("led", write_cell({"backend": {"lighting": {"ambient_range": [0.35, 0.35], "key_light_range": [1.2, 1.2]}}}))
    sim.connect()
    sim.move_linear(plan.hover)
    window = {"cam_left": PixelWindow(1000, 900, 320, 320)}
    first, second = (sim.capture(window)["cam_left"].image.astype(np.float64) for _ in range(2))
    difference = first - second
    difference -= difference.mean()  # the lamp's 1 % flicker moves the whole frame together
    level = (first + second) / 2
    usable = (level > 10) & (level < 245)
    expected = 2 * np.mean([expected_noise_variance_dn(v, sim._settings.sensor) for v in level[usable]])
    assert difference[usable].var() == pytest.approx(expected, rel=0.15)


@pytest.mark.slow
def test_a_bent_lead_changes_which_offsets_insert_and_shows_in_the_crops(write_cell: Callable[..., Path]) -> None:
    from core.crops import cut_crop, servo_views
    from sim.contact import hole_centres, pins_fit

    straight_cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}, "straight.yaml")
    bent_cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0, "lead_tip_std_mm": {"led": 0.06}}}}, "bent.yaml")
    views = None
    crops, fits = {}, {}
    for name, cell in (("straight", straight_cell), ("bent", bent_cell)):
        sim, recipe, plan = sim_backend("led", cell)
        sim.connect()
        sim.move_linear(plan.feeder_pick)
        assert sim.gripper_close()
        held = sim._held
        assert (held.tip_offsets is None) == (name == "straight")
        sim.move_linear(plan.hover)
        holes = hole_centres(recipe, sim._board.cell_from_board, sim._board.hole_errors[recipe.name])
        grid = [plan.hover.position + plan.basis[0] * x * MM + plan.basis[1] * y * MM
                for x in np.linspace(-0.4, 0.4, 33) for y in np.linspace(-0.4, 0.4, 33)]
        fits[name] = {i for i, p in enumerate(grid) if pins_fit(recipe, plan.hover.with_position(p) @ held.tcp_from_part, holes,
                                                               plan.direction, held.tip_offsets)}
        views = views or servo_views(sim._cell, recipe, plan)
        frames = sim.capture(views.windows)
        crops[name] = cut_crop(frames["cam_left"], views.cameras["cam_left"], views.crops["cam_left"]).astype(np.float64)
        bent_from = held.tip_offsets
    assert bent_from is not None and float(np.abs(bent_from).max()) > 0.02 * MM
    assert fits["straight"] and fits["bent"] != fits["straight"], "the same TCP offsets no longer all insert"
    # the same world but the leads: the crops differ by more than the sensor's noise, where the leads are
    difference = np.abs(crops["bent"] - crops["straight"]).mean(axis=2)
    assert float(np.percentile(difference, 99.5)) > 40.0


def _recipe_in_mode(recipe: Path, mode: str, tmp_path: Path) -> Path:
    import yaml

    data = yaml.safe_load(recipe.read_text())
    data.setdefault("servo", {})["mode"] = mode
    path = tmp_path / f"led-{mode}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize(("cell_name", "capture"), [("sim.yaml", "together"), ("sim-modern.yaml", "together"), ("sim.yaml", "one_after_another")])
@pytest.mark.slow
def test_fit_time_model_recovers_the_latencies_a_run_was_made_with(
    trained_led: tuple[Path, Path], tmp_path: Path, cell_name: str, capture: str, write_cell: Callable[..., Path]
) -> None:
    """From stop-and-go servoing, where every capture after a move waits for the arm to rest."""
    import shutil

    import yaml

    from cell.running.backends import backend_settings
    from core.cell_config import load_cell_config
    from tests.conftest import SIM_CELL, cell_command

    recipe, trained = trained_led
    recipe = _recipe_in_mode(recipe, "stop_and_go", tmp_path)
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    # the ideal world: an arm that stops dead, so every rest is the profile's own (the published world's
    # ring-down makes each rest depend on the moves before it)
    cell = write_cell({"extends": [str(SIM_CELL.parent / cell_name), str(SIM_CELL.parent / "tolerances" / "ideal.yaml")]},
                      "recorded-on.yaml")
    if capture != "together":
        cell = write_cell({"extends": str(cell), "camera_capture": capture}, "recorded.yaml")
    cell_command("run", str(recipe), "--cell", str(cell), "--insertions", "3", "--initial-error-mm", "0.5",
                 "--workspace", str(workspace), "--no-snapshots")
    run_dir = sorted((workspace / "led" / "runs").iterdir())[-1]
    fitted = tmp_path / "fitted.yaml"
    output = cell_command("fit-time-model", str(run_dir), "--cell", str(cell), "--out", str(fitted))
    assert "unexplained" in output["output"]
    truth = backend_settings(load_cell_config(cell), cell).time_model  # type: ignore[attr-defined]
    profile = yaml.safe_load(fitted.read_text())["backend"]["time_model"]
    assert profile["trigger"] == truth.trigger
    assert yaml.safe_load(fitted.read_text())["camera_capture"] == capture
    # the profile of a short move depends on the square root of its length: the arm's few micrometres of
    # reported-pose error leave about a millisecond of scatter in what a move should have cost
    assert profile["command_latency_s"] == pytest.approx(truth.command_latency_s, abs=1.5e-3)
    # the controller's tick between a move and the next capture (a millisecond) is part of the rest
    assert profile["capture_settle_s"] == pytest.approx(truth.capture_settle_s, abs=2e-3)
    for name in ("cam_left", "cam_right"):
        assert profile["cameras"][name]["exposure_s"] == pytest.approx(truth.camera_timing(name).exposure_s, abs=2e-4)
    # the fitted profile is a file a cell config can build on
    profiles = [str(SIM_CELL.parent / "profiles" / ("paper.yaml" if cell_name == "sim.yaml" else "modern.yaml")), str(fitted)]
    twin_path = write_cell({"extends": [str(cell), *profiles]}, "twin.yaml")
    twin = backend_settings(load_cell_config(twin_path), twin_path).time_model  # type: ignore[attr-defined]
    assert load_cell_config(twin_path).camera_capture == capture
    assert twin.trigger == truth.trigger and twin.camera_timing("cam_left").exposure_s == pytest.approx(truth.camera.exposure_s, abs=2e-4)


@pytest.mark.slow
def test_fit_time_model_from_continuous_servoing_keeps_what_it_cannot_tell(
    trained_led: tuple[Path, Path], tmp_path: Path,
) -> None:
    """Continuous servoing never waits for rest before a capture: the rest is not in its records, so
    the base profile's is kept (and said), while the latencies and exposures are fitted."""
    import shutil

    import yaml

    from tests.conftest import SIM_CELL, cell_command

    recipe, trained = trained_led
    recipe = _recipe_in_mode(recipe, "continuous", tmp_path)
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    recorded_on, fitted_from = SIM_CELL, SIM_CELL.parent / "sim-modern.yaml"  # paper's cameras, a modern base
    cell_command("run", str(recipe), "--cell", str(recorded_on), "--insertions", "3", "--initial-error-mm", "0.5",
                 "--workspace", str(workspace), "--no-snapshots")
    run_dir = sorted((workspace / "led" / "runs").iterdir())[-1]
    iterations = [i for r in json.loads((run_dir / "summary.json").read_text())["records"] for i in r.get("servo_iterations") or []]
    assert any(i["while_moving"] for i in iterations), "the run captured while moving"
    fitted = tmp_path / "fitted.yaml"
    output = cell_command("fit-time-model", str(run_dir), "--cell", str(fitted_from), "--out", str(fitted))["output"]
    assert "not in these records" in output and "capture_settle_s" in output
    profile = yaml.safe_load(fitted.read_text())["backend"]["time_model"]
    assert profile["capture_settle_s"] == 0.0, "the modern base's rest, kept"
    assert profile["command_latency_s"] == pytest.approx(0.006, abs=1.5e-3)
    assert profile["cameras"]["cam_left"]["exposure_s"] == pytest.approx(0.078, abs=2e-4), "the recording's own exposure"
    assert profile["trigger"] == "software"


def test_a_move_in_progress_follows_its_trapezoid() -> None:
    from core.geometry import Pose
    from sim.motion import LinearMove

    move = LinearMove(Pose(np.zeros(3)), Pose(np.array([0.002, 0.0, 0.0])), 1.0, 0.05, 0.8)
    assert move.end_s == pytest.approx(1.0 + trapezoid_time(0.002, 0.05, 0.8))
    positions = [move.pose_at(t).position[0] for t in np.linspace(0.9, move.end_s + 0.1, 200)]
    assert positions[0] == 0.0 and positions[-1] == pytest.approx(0.002)
    assert all(b >= a for a, b in zip(positions, positions[1:], strict=False)), "never backwards"
    half = move.pose_at((move.start_s + move.end_s) / 2).position[0]
    assert half == pytest.approx(0.001), "a rest-to-rest profile is symmetric"
    early = move.pose_at(1.01).position[0]
    assert early == pytest.approx(0.5 * 0.8 * 0.01**2), "it starts at the arm's acceleration"


@pytest.mark.slow
def test_a_frame_exposed_while_the_arm_moves_is_blurred_along_the_path(write_cell: Callable[..., Path]) -> None:
    import cv2

    from core.crops import servo_views

    cell = write_cell({"backend": {"sensor": {"enabled": False}, "uncertainty": {"grasp_failure_probability": 0.0}}}, "blur.yaml")
    sim, recipe, plan = sim_backend("led", cell)
    sim.connect()
    sim.move_linear(plan.feeder_pick)
    assert sim.gripper_close()
    sim.move_linear(plan.hover)
    window = {"cam_left": servo_views(sim._cell, recipe, plan).windows["cam_left"]}
    exposure = sim._settings.time_model.camera_timing("cam_left").exposure_s
    assert exposure > 0.05, "the paper profile's long exposure"
    target = plan.hover.with_position(plan.hover.position + plan.basis[0] * 2.0 * MM)

    def gray(frame_set: dict) -> np.ndarray:
        return frame_set["cam_left"].image.astype(np.float64).mean(axis=2)

    at_start = gray(sim.capture(window))
    sim.start_move_linear(target, fine=True)
    moving_from = sim.true_tcp_pose().position
    blurred = gray(sim.capture(window))
    assert float(np.linalg.norm(sim.true_tcp_pose().position - moving_from)) > 1.0 * MM, "it moved during the exposure"
    sim.move_linear(target, fine=True)
    at_end = gray(sim.capture(window))

    sim.move_linear(target.with_position(target.position - plan.direction * 40 * MM))
    board_only = gray(sim.capture(window))  # the part out of the window

    def part(image: np.ndarray) -> np.ndarray:
        return cv2.dilate((np.abs(image - board_only) > 30).astype(np.uint8), np.ones((3, 3), np.uint8))[:, 1:] > 0

    def steepest_edges(image: np.ndarray, where: np.ndarray) -> float:  # across the motion
        return float(np.percentile(np.abs(np.diff(image, axis=1))[where], 99))

    swept = np.abs(at_end - at_start) > 60  # where the part was at the start or is at the end
    assert swept.sum() > 200
    between = np.minimum(np.abs(blurred - at_start), np.abs(blurred - at_end))[swept]
    assert float(np.mean(between > 10)) > 0.5, "the moving frame is neither end pose but a mix of the path"
    sharp = min(steepest_edges(at_start, part(at_start)), steepest_edges(at_end, part(at_end)))
    assert steepest_edges(blurred, part(blurred)) < 0.5 * sharp


@pytest.mark.slow
def test_a_short_exposure_while_moving_stays_sharp(write_cell: Callable[..., Path]) -> None:
    from core.crops import servo_views

    changes = {"sensor": {"enabled": False}, "uncertainty": {"grasp_failure_probability": 0.0},
               "time_model": {"camera": {"exposure_s": 0.0001}}}  # 0.1 ms at up to 50 mm/s: 5 um, a sixth of a pixel
    sim, recipe, plan = sim_backend("led", write_cell({"backend": changes}, "short.yaml"))
    sim.connect()
    sim.move_linear(plan.feeder_pick)
    assert sim.gripper_close()
    sim.move_linear(plan.hover)
    window = {"cam_left": servo_views(sim._cell, recipe, plan).windows["cam_left"]}
    at_rest = sim.capture(window)["cam_left"].image.astype(np.float64)
    sim.start_move_linear(plan.hover.with_position(plan.hover.position + plan.basis[0] * 2.0 * MM), fine=True)
    sim.capture(window)  # accelerating
    moving = sim.capture(window)["cam_left"].image.astype(np.float64)
    assert sim.now() < sim._motion_end_s, "still moving"

    def sharpness(image: np.ndarray) -> float:
        return float(np.abs(np.diff(image, axis=1)).sum() + np.abs(np.diff(image, axis=0)).sum())

    assert not np.array_equal(moving, at_rest), "the part has moved"
    assert sharpness(moving) == pytest.approx(sharpness(at_rest), rel=0.03)


def test_a_profile_from_an_initial_speed_ends_at_rest_on_its_target() -> None:
    from sim.motion import along_segments, profile_segments

    speed, accel = 0.05, 0.8
    for distance, v0 in ((0.0005, 0.0), (0.0005, 0.02), (0.0001, 0.03), (0.0005, -0.02), (0.1, 0.01), (0.0, 0.02)):
        segments = profile_segments(distance, v0, speed, accel)
        position, velocity = along_segments(segments, v0, sum(d for d, _ in segments))
        assert position == pytest.approx(distance, abs=1e-12) and velocity == pytest.approx(0.0, abs=1e-12)
        assert all(d >= 0 and abs(a) <= accel for d, a in segments)
        peak = max(abs(along_segments(segments, v0, t)[1]) for t in np.linspace(0, sum(d for d, _ in segments), 200))
        assert peak <= max(speed, abs(v0)) + 1e-12
    rest = profile_segments(0.0005, 0.0, speed, accel)
    assert sum(d for d, _ in rest) == pytest.approx(trapezoid_time(0.0005, speed, accel))
    carried = profile_segments(0.0005, 0.02, speed, accel)
    assert sum(d for d, _ in carried) < sum(d for d, _ in rest), "moving towards the target already saves time"


def test_a_move_commanded_during_another_carries_the_arms_motion_on() -> None:
    from core.geometry import Pose
    from sim.motion import LinearMove

    first = LinearMove(Pose(np.zeros(3)), Pose(np.array([0.0005, 0.0, 0.0])), 0.0, 0.05, 0.8)
    t = 0.5 * first.end_s
    here, velocity = first.pose_at(t), first.velocity_at(t)
    second = LinearMove(here, Pose(np.array([0.0004, 0.0002, 0.0])), t, 0.05, 0.8, tuple(velocity))
    for dt in (1e-6, 1e-4):  # no jump in position or velocity where one move takes over from the other
        assert np.allclose(second.pose_at(t + dt).position, first.pose_at(t).position + velocity * dt, atol=1e-8)
        assert np.allclose(second.velocity_at(t + dt), velocity, atol=0.8 * dt * 2 + 1e-9)
    assert np.allclose(second.pose_at(second.end_s).position, [0.0004, 0.0002, 0.0])
    assert np.allclose(second.velocity_at(second.end_s - 1e-9), 0.0, atol=1e-6)


def test_the_sim_reports_the_arms_pose_at_a_past_instant_of_a_replaced_move() -> None:
    sim, _, plan = sim_backend("led")
    sim.connect()
    sim.move_linear(plan.hover, fine=True)
    first = plan.hover.with_position(plan.hover.position + plan.basis[0] * 0.5 * MM)
    sim.start_move_linear(first, fine=True)
    early = sim.now() + 0.01
    sim.account_compute(0.02)
    during_first = sim.true_tcp_pose()  # not yet replaced: this is where the first move has the arm now
    at_early = sim._pose_at(early).position
    sim.start_move_linear(first.with_position(first.position + plan.basis[1] * 0.3 * MM), fine=True)
    sim.account_compute(0.01)
    reported = sim.tcp_pose_at(early).position
    assert float(np.linalg.norm(reported - at_early)) < 6 * sim._settings.arm.reported_pose_std_mm * MM + 1e-9
    assert 0.0 < float(np.linalg.norm(at_early - plan.hover.position)) < float(np.linalg.norm(during_first.position - plan.hover.position))
    with pytest.raises(Exception, match="later than now"):
        sim.tcp_pose_at(sim.now() + 0.1)
    sim.wait_for_motion()
    assert sim.now() >= sim._motion_end_s


def test_waiting_for_the_arm_to_near_its_target_returns_before_it_stops() -> None:
    sim, _, plan = sim_backend("led")
    sim.connect()
    sim.move_linear(plan.hover, fine=True)
    target = plan.hover.with_position(plan.hover.position + plan.basis[0] * 0.5 * MM)
    sim.start_move_linear(target, fine=True)
    sim.wait_for_motion(within_m=0.05 * MM)
    remaining = float(np.linalg.norm(sim._pose_at(sim.now()).position - sim._move.end.position))
    assert 0.0 < remaining <= 0.05 * MM and sim.now() < sim._move.end_s, "near, and still moving"
    assert float(np.linalg.norm(sim._pose_at(sim.now() - 0.001).position - sim._move.end.position)) > 0.05 * MM, "not long after"
    sim.wait_for_motion()
    assert sim.now() >= sim._motion_end_s


def test_a_gripper_stroke_costs_its_time_and_opening_an_open_gripper_only_its_status() -> None:
    sim, _, _ = sim_backend("led")
    model = sim._settings.time_model
    charged = []
    for action in (sim.gripper_open, sim.gripper_open, sim.gripper_close, sim.gripper_open, sim.gripper_open):
        before = sim.now()
        action()
        charged.append(sim.now() - before)
    stroke, status = model.gripper_s, model.gripper_status_s
    assert status < stroke
    assert charged == pytest.approx([stroke, status, stroke, stroke, status]), "the first open: its state unknown"
