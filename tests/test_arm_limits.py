"""The arm's motion as the sim charges it: the UR5e's kinematics, joint-space transits, blended
corners and the fingers' travel, every move of real cycles inside the arm's published limits."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from py_trees.common import Status

from core.cell_config import load_cell_config
from core.errors import BackendError
from core.geometry import MM, Pose, rotation_z
from core.ur_kinematics import (
    MAX_JOINT_SPEED_RAD_S,
    ArmModel,
    forward,
    line_acceleration_limit,
    line_rates,
    peak_joint_acceleration,
)
from sim.backend import SimBackend
from sim.motion import LinearMove, trapezoid_time
from tests.sim_helpers import sim_backend
from tests.test_tree import run_cycle

UR5E_TCP_SPEED_M_S = 1.0  # UR5e technical specifications: typical TCP speed


def test_the_inverse_kinematics_puts_the_tcp_where_asked_across_the_cell() -> None:
    arm = ArmModel(tool_length_m=0.17)
    rng = np.random.default_rng(3)
    for _ in range(40):
        tcp = Pose(np.array([rng.uniform(0.2, 0.55), rng.uniform(-0.15, 0.2), rng.uniform(0.02, 0.2)]), rotation_z(rng.uniform(-1, 1)))
        q = arm.joints_for(tcp)
        back = arm.tcp_for(q)
        assert np.allclose(back.position, tcp.position, atol=1e-9)
        assert np.allclose(back.rotation, tcp.rotation, atol=1e-9)
        flange = forward(q)
        assert flange[2, 2] == pytest.approx(-1.0)  # the tool points down
        assert q[1] < 0 and q[2] > 0  # elbow up: the seed's branch


def _record_moves(sim: SimBackend) -> list[Any]:
    """Every move the sim commits or takes over with, in order."""
    moves: list[Any] = []
    commit, take_over = sim._commit, sim.start_move_linear

    def committing(move: Any) -> None:
        commit(move)
        moves.append(move)

    def taking_over(target: Pose, fine: bool = False) -> None:
        before = sim._move
        take_over(target, fine)
        if sim._move is not before:
            moves.append(sim._move)

    sim._commit = committing  # type: ignore[method-assign]
    sim.start_move_linear = taking_over  # type: ignore[method-assign]
    return moves


def _joint_demand(moves: list[Any], arm: ArmModel, step_s: float = 0.002) -> tuple[np.ndarray, np.ndarray, float]:
    """Peak speed and acceleration per joint, and the peak TCP speed, of the arm's trajectory through
    the moves. A guarded descent is charged on the clock without a move of its own (its pose jumps):
    the trajectory is split there, and the descent's own profile is checked apart."""
    starts = [move.start_s for move in moves]
    jumps = {index for index in range(1, len(moves))  # the arm was put somewhere between these moves
             if np.linalg.norm(moves[index].start.position - moves[index - 1].pose_at(moves[index].start_s).position) > 1e-6}
    segments: list[list[np.ndarray]] = [[]]
    active = 0
    for t in np.arange(starts[0], max(move.end_s for move in moves), step_s):
        index = int(np.searchsorted(starts, t, side="right")) - 1
        if index != active and any(active < jump <= index for jump in jumps):
            segments.append([])
        active = index
        segments[-1].append(moves[index].pose_at(float(t)).position)
    peak_speed, peak_acceleration, tcp_speed = np.zeros(6), np.zeros(6), 0.0
    for positions in segments:
        if len(positions) < 3:
            continue
        joints, last = [], None
        for position in positions:
            last = arm.joints_for(Pose(position, np.eye(3)), last)
            joints.append(last)
        speed = np.diff(np.asarray(joints), axis=0) / step_s
        acceleration = np.diff(speed, axis=0) / step_s
        peak_speed = np.maximum(peak_speed, np.abs(speed).max(axis=0))
        peak_acceleration = np.maximum(peak_acceleration, np.abs(acceleration).max(axis=0))
        tcp_speed = max(tcp_speed, float(np.max(np.linalg.norm(np.diff(np.asarray(positions), axis=0), axis=1)) / step_s))
    return peak_speed, peak_acceleration, tcp_speed


# the LED in the fast tier; the other four (2-3.5 s each) in the whole suite
@pytest.mark.parametrize("component", [pytest.param(name, marks=() if name == "led" else pytest.mark.slow)
                                       for name in ("ph", "led", "c1", "dsub", "c2")])
def test_every_move_of_two_cycles_stays_inside_the_ur5e_limits(component: str, write_cell: Callable[..., Path]) -> None:
    cell_path = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}})
    cell = load_cell_config(cell_path)
    assert cell.motion.transit == "joint" and cell.motion.blend_radius_mm > 0 and cell.gripper_clearance_mm is not None
    sim, recipe, plan = sim_backend(component, cell_path)
    moves = _record_moves(sim)
    for _ in range(2):  # the second cycle's return blends out of the first's retract
        status, _, _ = run_cycle(sim, recipe, plan, (0.3, -0.2))
        assert status == Status.SUCCESS
    assert any(type(move).__name__ == "JointMove" for move in moves)
    assert any(type(move).__name__ == "BlendedMove" for move in moves)
    arm = ArmModel(tuple(float(v) * MM for v in cell.workspace.robot_base_mm), cell.motion.tool_length_mm * MM)  # type: ignore[arg-type]
    tm = sim._settings.time_model
    probe = LinearMove(plan.hover, plan.hover.with_position(plan.hover.position + plan.direction * 3 * MM), moves[-1].end_s + 1.0,
                       tm.probe_speed_mm_s * MM, tm.probe_acceleration_mm_s2 * MM)
    peak_speed, peak_acceleration, tcp_speed = _joint_demand([*moves, probe], arm)
    assert np.all(peak_speed <= MAX_JOINT_SPEED_RAD_S), peak_speed
    limits = np.asarray(cell.motion.joint_acceleration_rad_s2)
    assert np.all(peak_acceleration <= limits * 1.02), (peak_acceleration, limits)  # 2 %: finite differences at a profile's steps
    assert tcp_speed <= UR5E_TCP_SPEED_M_S


def test_a_joint_move_takes_its_leading_joints_time_and_ends_at_the_target() -> None:
    sim, _, plan = sim_backend("led")
    sim.move_linear(plan.feeder_approach)
    arm = sim._arm_model
    q_start = arm.joints_for(plan.feeder_approach)
    q_end = arm.joints_for(plan.above_hole, q_start)
    limits = sim._cell.motion.joint_acceleration_rad_s2
    expected = max(trapezoid_time(abs(d), math.pi, a) for d, a in zip(q_end - q_start, limits, strict=True))
    started = sim.now()
    sim.move_joint(plan.above_hole)
    took = sim.now() - started
    tm = sim._settings.time_model
    assert took == pytest.approx(expected + tm.command_latency_s + tm.settle_s, abs=1e-6)
    assert np.linalg.norm(sim._tcp.position - plan.above_hole.position) < 0.1 * MM  # the arm's repeatability apart
    linear = trapezoid_time(float(np.linalg.norm(plan.above_hole.position - plan.feeder_approach.position)),
                            sim._cell.motion.speed_mm_s * MM, sim._cell.motion.acceleration_mm_s2 * MM)
    assert expected < linear  # why the cell transits joint by joint


def test_a_joint_move_whose_path_leaves_the_workspace_is_refused_before_it_moves(write_cell: Callable[..., Path]) -> None:
    # both ends 60 mm up, inside a box that ends at 80 mm; a joint move between them arcs up to some 90 mm
    cell_path = write_cell({"workspace": {"min_mm": [150.0, -160.0, 15.0], "max_mm": [650.0, 250.0, 80.0]}})
    sim, _, _ = sim_backend("led", cell_path)
    start, end = Pose(np.array([0.2, 0.2, 0.06]), np.eye(3)), Pose(np.array([0.55, -0.15, 0.06]), np.eye(3))
    sim.move_linear(start)
    before = sim.now()
    with pytest.raises(BackendError, match="passes .* outside the cell's workspace box"):
        sim.move_joint(end)
    assert np.linalg.norm(sim.tcp_pose().position - start.position) < 0.1 * MM
    assert sim.now() - before < 0.01
    sim.move_linear(end)  # the straight line between them stays inside


def test_a_blend_cuts_the_corner_within_its_radius_and_saves_the_stop() -> None:
    sim, _, _ = sim_backend("led")
    radius = sim._cell.motion.blend_radius_mm * MM
    # over the board, across and then down: the two moves' joint accelerations fit together (near the
    # feeders, with the arm folded, a lift's and a transit's do not: there the second waits)
    low, corner, end = (Pose(np.array(p), np.eye(3)) for p in ((0.3, 0.0, 0.06), (0.4, 0.0, 0.06), (0.4, 0.0, 0.03)))

    def timed(blend: float) -> tuple[float, list[np.ndarray]]:
        sim.move_linear(low)
        started = sim.now()
        sim.move_linear(corner, blend_m=blend)
        sim.move_linear(end)
        moves = [move for move in sim._recent_moves if move.start_s >= started - 1e-9]
        samples = []
        for t in np.linspace(moves[0].start_s, sim.now(), 400):
            move = [m for m in moves if m.start_s <= t][-1]
            samples.append(move.pose_at(float(t)).position)
        return sim.now() - started, samples

    stopped, _ = timed(0.0)
    blended, path = timed(radius)
    assert blended < stopped - 0.1
    assert np.linalg.norm(path[-1] - end.position) < 0.1 * MM

    def from_corner_path(point: np.ndarray) -> float:
        distances = []
        for a, b in ((low.position, corner.position), (corner.position, end.position)):
            along = np.clip((point - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
            distances.append(float(np.linalg.norm(point - (a + along * (b - a)))))
        return min(distances)

    assert max(from_corner_path(point) for point in path) <= radius + 0.2 * MM


def test_the_fingers_open_only_past_the_part_and_a_pre_grasp_opening_runs_while_the_arm_moves() -> None:
    sim, recipe, plan = sim_backend("c2")
    sim.connect()
    try:
        tm = sim._settings.time_model
        clearance = sim._cell.gripper_clearance_mm
        assert clearance is not None and plan.gripper_open_m == pytest.approx((recipe.body.grip_width_mm + clearance) * MM)
        sim.move_linear(plan.feeder_approach)
        before = sim.now()
        sim.gripper_open(plan.gripper_open_m)  # from fully open: a long travel, but nothing to wait for
        assert sim.now() - before == pytest.approx(tm.command_latency_s)
        sim.move_linear(plan.feeder_pick, fine=True)
        before = sim.now()
        assert sim.gripper_close()
        assert sim.now() - before == pytest.approx(clearance * MM / (tm.gripper_speed_mm_s * MM) + tm.gripper_detect_s)
        assert sim.now() - before < tm.gripper_s / 3
    finally:
        sim.disconnect()


@pytest.mark.parametrize("start_mm, end_mm", [((300.0, 0.0, 33.0), (300.0, 0.0, 63.0)), ((400.0, 18.0, 55.0), (400.0, 18.0, 28.0)),
                                              ((250.0, -100.0, 60.0), (420.0, 60.0, 60.0))])
def test_a_line_at_its_joint_limited_acceleration_brings_one_joint_to_its_limit_and_none_beyond(
    start_mm: tuple[float, float, float], end_mm: tuple[float, float, float]
) -> None:
    arm = ArmModel(tool_length_m=0.17)
    limits = np.array([13.0, 6.0, 19.5, 19.5, 19.5, 19.5])
    start, end = (Pose(np.array(p) * MM, np.eye(3)) for p in (start_mm, end_mm))
    most = line_acceleration_limit(arm, start, end, limits)

    def peak_ratio(acceleration: float) -> float:
        move = LinearMove(start, end, 0.0, 10.0, acceleration)  # no speed limit: the profile speeds up and brakes
        return float(np.max(peak_joint_acceleration(arm, move.pose_at, 0.0, move.end_s, step_s=0.001) / limits))

    assert 0.97 < peak_ratio(most) < 1.02  # at the limit (finite differences at the profile's switch apart)
    assert peak_ratio(1.1 * most) > 1.05


def test_a_line_the_kinematics_cannot_follow_keeps_the_fixed_acceleration() -> None:
    motion = load_cell_config(Path(__file__).parent.parent / "configs" / "cells" / "sim.yaml").motion
    assert motion.linear_acceleration == "joint_limits"
    arm = ArmModel(tool_length_m=motion.tool_length_mm * MM)
    start, beyond_reach = Pose(np.array([0.3, 0.0, 0.06]), np.eye(3)), Pose(np.array([1.5, 0.0, 0.06]), np.eye(3))
    assert line_rates(arm, motion, start, beyond_reach, fine=False)[1] == pytest.approx(motion.acceleration_mm_s2 * MM)
