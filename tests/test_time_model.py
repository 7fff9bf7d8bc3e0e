"""The simulated cell's clock and noise against their definitions: move and capture times, the
controller's own time, the arm's scatter and the sensor's noise (statistics over many draws)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from core.backend import PixelWindow
from core.backend_worker import BackendWorker
from core.geometry import MM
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
        speed = (motion.fine_speed_mm_s if fine else motion.speed_mm_s) * MM
        accel = (motion.fine_acceleration_mm_s2 if fine else motion.acceleration_mm_s2) * MM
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


def test_sequential_capture_adds_the_cameras_and_parallel_capture_waits_for_the_slowest() -> None:
    fast, slow = CameraTiming(exposure_s=0.002), CameraTiming(exposure_s=0.05)
    windows = {"left": (320, 320), "right": (256, 256)}
    sequential = TimeModel(trigger="sequential", camera=fast, cameras={"right": slow})
    parallel = TimeModel(trigger="parallel", camera=fast, cameras={"right": slow})
    assert sequential.capture_s(windows) == pytest.approx(fast.capture_s(320, 320) + slow.capture_s(256, 256))
    assert parallel.capture_s(windows) == pytest.approx(max(fast.capture_s(320, 320), slow.capture_s(256, 256)))


@pytest.mark.parametrize("trigger", ["sequential", "parallel"])
def test_a_capture_waits_for_the_arm_to_rest_then_charges_its_trigger_mode(
    write_cell: Callable[..., Path], trigger: str
) -> None:
    changes = {"backend": {"time_model": {"trigger": trigger, "capture_settle_s": 0.05, "charge_compute_time": False}}}
    sim, _, plan = sim_backend("led", write_cell(changes))
    sim.connect()
    windows = {"cam_left": PixelWindow(0, 0, 320, 320), "cam_right": PixelWindow(100, 50, 320, 200)}
    tm = sim._settings.time_model
    sim.move_linear(plan.hover)
    moved_at = sim.now()
    frames = sim.capture(windows)
    left, right = (tm.camera_timing(name).capture_s(w.width, w.height) for name, w in windows.items())
    assert frames["cam_left"].timestamp_s == pytest.approx(moved_at + 0.05 + tm.camera.trigger_latency_s)
    if trigger == "sequential":
        assert frames["cam_right"].timestamp_s == pytest.approx(frames["cam_left"].timestamp_s + left)
        assert sim.now() == pytest.approx(moved_at + 0.05 + left + right)
    else:
        assert frames["cam_right"].timestamp_s == pytest.approx(frames["cam_left"].timestamp_s)
        assert sim.now() == pytest.approx(moved_at + 0.05 + max(left, right))
    at_rest = sim.now()
    sim.capture(windows)
    assert sim.now() - at_rest == pytest.approx(tm.capture_s({n: (w.width, w.height) for n, w in windows.items()})), (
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
