"""The loopback world and motion model: board holes and feeders, trapezoidal speed profiles, straight-line moves."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from core.ur_kinematics import SEED, forward, inverse

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float
    z: float = 0.0

    def contains(self, x: float, y: float, margin: float = 1e-9) -> bool:
        return math.hypot(x - self.x, y - self.y) <= self.radius + margin


@dataclass(frozen=True)
class WorldConfig:
    """The simulated cell, from the ``--world`` JSON file (metres, radians, seconds)."""

    initial_tcp: list[float]
    board_z: float = 0.0
    holes: list[Circle] = field(default_factory=list)
    feeders: list[Circle] = field(default_factory=list)
    stiffness_n_per_m: float = 20000.0
    protective_stop_force_n: float = 150.0
    time_scale: float = 1.0
    unlock_delay_s: float = 0.0
    gripper_status_lag_s: float = 0.0  # a real gripper's status registers trail its commands
    rtde_answered_connections: int = 1_000_000  # later RTDE connections are accepted, then never answered
    malformed_packet_after_s: float = 0.0  # > 0: that long into the first output stream, one packet with a bad size
    feeder_z_tolerance: float = 0.002
    part_contact_pos: int = 227
    max_output_hz: float = 500.0
    protective_stop_in_move: int = 0  # > 0: a protective stop halfway through that move (counted from 1)
    tool_length_m: float = 0.17  # flange to TCP, for moveJ's kinematics (the cell's motion.tool_length_mm)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldConfig:
        scalars = {
            "board_z": float,
            "stiffness_n_per_m": float,
            "protective_stop_force_n": float,
            "time_scale": float,
            "unlock_delay_s": float,
            "gripper_status_lag_s": float,
            "rtde_answered_connections": int,
            "malformed_packet_after_s": float,
            "feeder_z_tolerance": float,
            "part_contact_pos": int,
            "max_output_hz": float,
            "protective_stop_in_move": int,
            "tool_length_m": float,
        }
        unknown = set(data) - set(scalars) - {"initial_tcp", "holes", "feeders"}
        if unknown:
            logger.warning("world keys ignored: %s", sorted(unknown))
        tcp = [float(v) for v in data.get("initial_tcp", [0.3, 0.0, 0.2, 0.0, math.pi, 0.0])]
        if len(tcp) != 6:
            raise ValueError("initial_tcp needs 6 values")
        holes = [Circle(float(h["x"]), float(h["y"]), float(h.get("radius", 0.0001))) for h in data.get("holes", [])]
        feeders = [
            Circle(float(f["x"]), float(f["y"]), float(f.get("radius", 0.002)), float(f.get("z", 0.0)))
            for f in data.get("feeders", [])
        ]
        options = {key: kind(data[key]) for key, kind in scalars.items() if key in data}
        world = cls(initial_tcp=tcp, holes=holes, feeders=feeders, **options)
        if world.time_scale <= 0 or world.max_output_hz <= 0:
            raise ValueError("time_scale and max_output_hz must be positive")
        return world


@dataclass(frozen=True)
class Profile:
    """Distance along a line over time: from speed ``v0`` up to ``vmax`` with ``accel``, ending at rest at ``length``."""

    length: float
    v0: float
    vmax: float
    accel: float

    def phases(self) -> tuple[float, float, float, float]:
        """Peak speed and the durations of the accelerating, cruising and braking phases."""
        if self.length <= 0 or self.accel <= 0:
            return 0.0, 0.0, 0.0, 0.0
        peak = max(min(self.vmax, math.sqrt(self.accel * self.length + 0.5 * self.v0**2)), self.v0)
        t_acc = max(peak - self.v0, 0.0) / self.accel
        s_acc = (self.v0 + peak) / 2 * t_acc
        s_brake = peak**2 / (2 * self.accel)
        t_cruise = max(self.length - s_acc - s_brake, 0.0) / peak if peak > 0 else 0.0
        return peak, t_acc, t_cruise, peak / self.accel

    @property
    def duration(self) -> float:
        _, t_acc, t_cruise, t_brake = self.phases()
        return t_acc + t_cruise + t_brake

    def at(self, t: float) -> tuple[float, float]:
        """(distance, speed) ``t`` seconds after the start."""
        peak, t_acc, t_cruise, t_brake = self.phases()
        if t <= 0:
            return 0.0, self.v0
        if t < t_acc:
            return self.v0 * t + 0.5 * self.accel * t * t, self.v0 + self.accel * t
        s_acc = (self.v0 + peak) / 2 * t_acc
        if t < t_acc + t_cruise:
            return s_acc + peak * (t - t_acc), peak
        tb = t - t_acc - t_cruise
        if tb < t_brake:
            return min(
                s_acc + peak * t_cruise + peak * tb - 0.5 * self.accel * tb * tb, self.length
            ), peak - self.accel * tb
        return self.length, 0.0


def distance(a: list[float], b: list[float]) -> float:
    return math.dist(a, b)


@dataclass
class Motion:
    """A straight-line move (or the braking of one) in simulated time."""

    start: list[float]
    target: list[float]
    profile: Profile
    t0: float
    move_number: int = 0
    is_async: bool = False
    is_stop: bool = False

    @classmethod
    def linear(cls, start: list[float], target: list[float], speed: float, accel: float, t0: float) -> Motion:
        length = distance(start[:3], target[:3]) or distance(start[3:], target[3:])
        return cls(list(start), list(target), Profile(length, 0.0, max(speed, 1e-6), max(accel, 1e-6)), t0)

    def fraction(self, t: float) -> float:
        if self.profile.length <= 0:
            return 1.0
        return min(self.profile.at(t - self.t0)[0] / self.profile.length, 1.0)

    def pose(self, t: float) -> list[float]:
        f = self.fraction(t)
        return [a + (b - a) * f for a, b in zip(self.start, self.target, strict=True)]

    def velocity(self, t: float) -> list[float]:
        if self.profile.length <= 0:
            return [0.0] * 6
        speed = self.profile.at(t - self.t0)[1]
        return [(b - a) / self.profile.length * speed for a, b in zip(self.start, self.target, strict=True)]

    @property
    def duration(self) -> float:
        return self.profile.duration

    def finished(self, t: float) -> bool:
        return t - self.t0 >= self.duration

    def braking(self, t: float, decel: float) -> Motion:
        """The motion that brings this one to rest from where it is at ``t`` with deceleration ``decel``."""
        speed = self.profile.at(t - self.t0)[1]
        here = self.pose(t)
        if speed <= 0 or self.profile.length <= 0:
            return Motion(here, here, Profile(0.0, 0.0, 1.0, 1.0), t, self.move_number, self.is_async, True)
        decel = max(decel, 1e-6)
        length = speed**2 / (2 * decel)
        unit = [(b - a) / self.profile.length for a, b in zip(self.start, self.target, strict=True)]
        end = [h + u * length for h, u in zip(here, unit, strict=True)]
        return Motion(here, end, Profile(length, speed, speed, decel), t, self.move_number, self.is_async, True)


def _flange(pose: list[float], tool_length_m: float) -> np.ndarray:
    rotation, _ = cv2.Rodrigues(np.asarray(pose[3:6], dtype=float).reshape(3, 1))
    flange = np.eye(4)
    flange[:3, :3] = rotation
    flange[:3, 3] = np.asarray(pose[:3], dtype=float) - rotation @ np.array([0.0, 0.0, tool_length_m])
    return flange


def _tcp(flange: np.ndarray, tool_length_m: float) -> list[float]:
    rotation = flange[:3, :3]
    position = flange[:3, 3] + rotation @ np.array([0.0, 0.0, tool_length_m])
    vector, _ = cv2.Rodrigues(rotation)
    return [float(v) for v in position] + [float(v) for v in vector.ravel()]


def _braking_along_velocity(motion: Motion, t: float, decel: float) -> Motion:
    """A curved motion's braking: along its velocity at ``t``, to rest with deceleration ``decel``."""
    here, velocity = motion.pose(t), motion.velocity(t)
    speed = math.sqrt(sum(v * v for v in velocity[:3]))
    if speed <= 0:
        return Motion(here, here, Profile(0.0, 0.0, 1.0, 1.0), t, motion.move_number, motion.is_async, True)
    length = speed**2 / (2 * max(decel, 1e-6))
    end = [h + v / speed * length for h, v in zip(here[:3], velocity[:3], strict=True)] + here[3:]
    return Motion(here, end, Profile(length, speed, speed, max(decel, 1e-6)), t, motion.move_number, motion.is_async, True)


@dataclass
class JointMotion(Motion):
    """A moveJ: the joints from the start's inverse kinematics to the target's along one profile of
    the leading joint (its speed and acceleration as commanded), the TCP through the UR5e's forward
    kinematics (core.ur_kinematics), so its path is an arc, not the line between the poses."""

    q_start: np.ndarray = field(default_factory=lambda: np.zeros(6))
    q_end: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tool_length_m: float = 0.17

    @classmethod
    def between(cls, start: list[float], target: list[float], speed: float, accel: float, t0: float,
                tool_length_m: float) -> JointMotion:
        q_start = inverse(_flange(start, tool_length_m), SEED)
        q_end = inverse(_flange(target, tool_length_m), q_start)
        lead = float(np.max(np.abs(q_end - q_start)))
        return cls(list(start), list(target), Profile(lead, 0.0, max(speed, 1e-6), max(accel, 1e-6)), t0,
                   q_start=q_start, q_end=q_end, tool_length_m=tool_length_m)

    def pose(self, t: float) -> list[float]:
        if self.fraction(t) >= 1.0:
            return list(self.target)
        q = self.q_start + self.fraction(t) * (self.q_end - self.q_start)
        return _tcp(forward(q), self.tool_length_m)

    def velocity(self, t: float) -> list[float]:
        step = 1e-4
        before, after = self.pose(max(t - step, self.t0)), self.pose(t + step)
        span = t + step - max(t - step, self.t0)
        return [(b - a) / span for a, b in zip(before[:3], after[:3], strict=True)] + [0.0, 0.0, 0.0]

    def braking(self, t: float, decel: float) -> Motion:
        return _braking_along_velocity(self, t, decel)


@dataclass(frozen=True)
class PathWaypoint:
    """One line of a path injected into the control script: movel or movej to a TCP pose, its speed,
    acceleration and blend radius."""

    joint: bool
    target: list[float]
    speed: float
    accel: float
    blend_m: float


@dataclass
class PathMotion(Motion):
    """A movePath: each waypoint's move is planned from the one before's target, and starts as soon
    as the arm is within that one's blend radius of it; the TCP follows the first move's start plus
    every started move's displacement (the orientation of the latest), so it cuts each blended
    corner and passes no further than the radius from it."""

    segments: list[Motion] = field(default_factory=list)

    @classmethod
    def through(cls, start: list[float], waypoints: list[PathWaypoint], t0: float, tool_length_m: float,
                step_s: float = 0.001) -> PathMotion:
        segments: list[Motion] = []
        origin, begin = list(start), t0
        for index, waypoint in enumerate(waypoints):
            if waypoint.joint:
                segment: Motion = JointMotion.between(origin, waypoint.target, waypoint.speed, waypoint.accel, begin, tool_length_m)
            else:
                segment = Motion.linear(origin, waypoint.target, waypoint.speed, waypoint.accel, begin)
            segments.append(segment)
            origin, end = list(waypoint.target), begin + segment.duration
            if index < len(waypoints) - 1 and waypoint.blend_m > 0:
                t = begin
                while t < end and distance(segment.pose(t)[:3], waypoint.target[:3]) > waypoint.blend_m:
                    t += step_s
                begin = min(t, end)
            else:
                begin = end
        # the segments carry the profiles; the path's own is empty
        return cls(list(start), list(waypoints[-1].target), Profile(0.0, 0.0, 1.0, 1.0), t0, segments=segments)

    @property
    def duration(self) -> float:
        return max(segment.t0 + segment.duration for segment in self.segments) - self.t0

    def _started(self, t: float) -> list[Motion]:
        return [segment for segment in self.segments if segment.t0 <= t] or self.segments[:1]

    def pose(self, t: float) -> list[float]:
        started = self._started(t)
        position = list(self.start[:3])
        for segment in started:
            here = segment.pose(t)
            position = [p + h - s for p, h, s in zip(position, here[:3], segment.start[:3], strict=True)]
        return position + started[-1].pose(t)[3:]

    def velocity(self, t: float) -> list[float]:
        total = [0.0] * 6
        for segment in self._started(t):
            total = [a + b for a, b in zip(total, segment.velocity(t), strict=True)]
        return total

    def braking(self, t: float, decel: float) -> Motion:
        return _braking_along_velocity(self, t, decel)
