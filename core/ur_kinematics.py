"""A UR5e's kinematics: forward from its published DH parameters, inverse by Newton steps along a
path (each pose seeded by the last, so the arm stays on one branch), the joint accelerations a TCP
trajectory asks of it, and the rates of a joint move inside the joints' limits.

DH parameters: Universal Robots, "DH parameters for calculations of kinematics and dynamics"
(UR5e: d1 0.1625, a2 -0.425, a3 -0.3922, d4 0.1333, d5 0.0997, d6 0.0996 m). Speed: every joint
180 deg/s (UR5e user manual, technical specifications). UR publishes no acceleration limit (its
joints are limited by torque): the cell config carries its own estimate (configs/cells/arms/ur5e.yaml).

The cell's TCP frames are yaw-only with z up; the flange points down (a half turn about x) and sits
the tool's length above the TCP, along the cell's z."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from core.geometry import MM, Pose

if TYPE_CHECKING:
    from core.cell_config import MotionLimits

Joints = Sequence[float] | np.ndarray

D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
MAX_JOINT_SPEED_RAD_S = math.pi
# Elbow up, wrist down, the tool over the table in front of the base (+x): a start for the first pose.
SEED = np.array([math.pi, -1.9, 1.9, -1.57, -1.57, 0.0])
FLANGE_DOWN = np.diag([1.0, -1.0, -1.0])


def _link(theta: float, index: int) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(ALPHA[index]), math.sin(ALPHA[index])
    return np.array([
        [ct, -st * ca, st * sa, A[index] * ct],
        [st, ct * ca, -ct * sa, A[index] * st],
        [0.0, sa, ca, D[index]],
        [0.0, 0.0, 0.0, 1.0],
    ])


def forward(q: Joints) -> np.ndarray:
    """The flange's 4x4 pose in the base frame."""
    pose = np.eye(4)
    for index, theta in enumerate(q):
        pose = pose @ _link(float(theta), index)
    return pose


def _error(target: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Position and rotation-matrix differences (no angle-axis: it vanishes at half a turn)."""
    here = forward(q)
    return np.concatenate([target[:3, 3] - here[:3, 3], 0.1 * (target[:3, :3] - here[:3, :3]).ravel()])


class Unreachable(ValueError):
    """No joint position puts the flange there from the seed's branch."""


def inverse(target: np.ndarray, seed: Joints, iterations: int = 50, tolerance: float = 1e-10) -> np.ndarray:
    """Joint positions near `seed` that put the flange at `target` (4x4, base frame)."""
    q = np.asarray(seed, dtype=float).copy()
    for _ in range(iterations):
        error = _error(target, q)
        if float(error @ error) < tolerance**2:
            return q
        jacobian = np.empty((12, 6))  # of the error, by forward differences
        for joint in range(6):
            step = np.zeros(6)
            step[joint] = 1e-7
            jacobian[:, joint] = (_error(target, q + step) - error) / 1e-7
        q = q - np.linalg.lstsq(jacobian, error, rcond=None)[0]
    raise Unreachable(f"no joint solution within {iterations} steps (flange at {np.round(target[:3, 3], 4).tolist()} m)")


@dataclass(frozen=True)
class ArmModel:
    """The arm as mounted: its base in the cell frame (translation only) and the tool's length."""

    base_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_length_m: float = 0.17

    def flange_for(self, tcp: Pose) -> np.ndarray:
        flange = np.eye(4)
        flange[:3, :3] = tcp.rotation @ FLANGE_DOWN
        flange[:3, 3] = tcp.position + np.array([0.0, 0.0, self.tool_length_m]) - np.asarray(self.base_m)
        return flange

    def joints_for(self, tcp: Pose, seed: Joints | None = None) -> np.ndarray:
        return inverse(self.flange_for(tcp), SEED if seed is None else seed)

    def tcp_for(self, q: Joints) -> Pose:
        flange = forward(q)
        rotation = flange[:3, :3] @ FLANGE_DOWN.T
        return Pose(flange[:3, 3] + np.asarray(self.base_m) - np.array([0.0, 0.0, self.tool_length_m]), rotation)


def peak_joint_acceleration(arm: ArmModel, pose_at: Callable[[float], Pose], start_s: float, end_s: float,
                            step_s: float = 0.004) -> np.ndarray:
    """Each joint's largest acceleration along a TCP trajectory (second differences every `step_s`)."""
    joints, last = [], None
    for t in np.arange(start_s, end_s + step_s, step_s):
        last = arm.joints_for(pose_at(float(t)), last)
        joints.append(last)
    if len(joints) < 3:
        return np.zeros(6)
    return np.abs(np.diff(np.asarray(joints), n=2, axis=0)).max(axis=0) / step_s**2


def profile_limits(delta_q: np.ndarray, speed_rad_s: float, accelerations_rad_s2: Sequence[float]) -> tuple[float, float]:
    """(speed, acceleration) of a joint move's progress s from 0 to 1 that keeps every joint inside its
    limits: all joints follow s, so joint i moves at delta_q[i] times its rate."""
    moving = np.abs(delta_q) > 1e-12
    if not np.any(moving):
        return 1.0, 1.0
    span = np.abs(delta_q[moving])
    return float(np.min(speed_rad_s / span)), float(np.min(np.asarray(accelerations_rad_s2, dtype=float)[moving] / span))


def joint_move_rates(arm: ArmModel, q_start: Joints, q_end: Joints, speed_rad_s: float, accelerations_rad_s2: Sequence[float],
                     tcp_speed_m_s: float = float("inf")) -> tuple[float, float]:
    """(speed, acceleration) of a joint move's progress inside every joint's limits and, where the
    path would carry the TCP faster, the TCP's speed limit too."""
    delta = np.asarray(q_end, dtype=float) - np.asarray(q_start, dtype=float)
    speed, acceleration = profile_limits(delta, speed_rad_s, accelerations_rad_s2)
    path = np.asarray([arm.tcp_for(np.asarray(q_start) + s * delta).position for s in np.linspace(0.0, 1.0, 65)])
    widest = float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1))) * (len(path) - 1)  # |dp/ds| at its largest
    if widest > 0:
        speed = min(speed, tcp_speed_m_s / widest)
    return speed, acceleration


def line_acceleration_limit(arm: ArmModel, start: Pose, end: Pose, accelerations_rad_s2: Sequence[float],
                            samples: int = 41) -> float:
    """The largest TCP acceleration of a rest-to-rest line from `start` to `end` (at `end`'s
    orientation) that keeps every joint inside `accelerations_rad_s2`. Along a profile that speeds
    up at a and brakes at a, the path parameter s has s'' = +-a and s'^2 = 2 a s (or 2 a (d - s)), so
    each joint's q'' = a (2 s q_ss + q_s) (or a (2 (d - s) q_ss - q_s)): its peak is a times one number
    of the path's geometry, and the limit follows by division. A cruise at a speed limit asks less."""
    offset = end.position - start.position
    length = float(np.linalg.norm(offset))
    if length <= 1e-9:
        return math.inf
    s = np.linspace(0.0, length, samples)
    q, last = [], None
    for along in s:
        last = arm.joints_for(end.with_position(start.position + offset * (along / length)), last)
        q.append(last)
    joints = np.asarray(q)
    q_s = np.gradient(joints, s, axis=0)
    q_ss = np.gradient(q_s, s, axis=0)
    column = s[:, None]
    speeding_up = np.abs(2.0 * column * q_ss + q_s)
    braking = np.abs(2.0 * (length - column) * q_ss - q_s)
    half = s <= length / 2  # the profile speeds up over the first half, brakes over the second
    demand = np.maximum(np.where(half[:, None], speeding_up, 0.0), np.where(~half[:, None], braking, 0.0)).max(axis=0)
    limits = np.asarray(accelerations_rad_s2, dtype=float)
    with np.errstate(divide="ignore"):
        return float(np.min(np.where(demand > 0, limits / demand, math.inf)))


LINE_MARGIN = 0.98  # below the joints' limits by more than a profile's sampling could hide


def line_rate_needs_start(motion: MotionLimits, fine: bool) -> bool:
    """Whether a line's rates depend on where it starts (else `line_rates` takes None for the start)."""
    return not fine and motion.linear_acceleration == "joint_limits"


def line_rates(arm: ArmModel, motion: MotionLimits, start: Pose | None, target: Pose, fine: bool) -> tuple[float, float]:
    """(speed m/s, acceleration m/s^2) of a line as the cell plans it: fine moves at the fine figures;
    the others at `acceleration_mm_s2`, or, with `linear_acceleration: joint_limits`, from rest at
    `start`, at the most the joints allow along this line (None for `start`: a line that takes over
    a moving arm, which keeps the fixed figure)."""
    if fine:
        return motion.fine_speed_mm_s * MM, motion.fine_acceleration_mm_s2 * MM
    acceleration = motion.acceleration_mm_s2 * MM
    if line_rate_needs_start(motion, fine) and start is not None:
        try:
            most = line_acceleration_limit(arm, start, target, motion.joint_acceleration_rad_s2)
        except Unreachable:  # the workspace and reach checks judge the line itself; its pace falls back
            most = math.inf
        if math.isfinite(most):  # a line of no length asks nothing of the joints: the fixed figure
            acceleration = LINE_MARGIN * most
    return motion.speed_mm_s * MM, acceleration


def leading_joint_limits(delta_q: np.ndarray, rates: tuple[float, float]) -> tuple[float, float]:
    """Progress rates as a UR's moveJ takes them: the speed and acceleration of the joint that moves furthest."""
    lead = float(np.max(np.abs(delta_q)))
    return rates[0] * lead, rates[1] * lead
