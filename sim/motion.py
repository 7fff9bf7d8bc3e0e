"""Time taken by the robot: trapezoidal velocity profiles, as a UR arm's linear moves."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.geometry import Pose


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move with bounded speed and acceleration."""
    if distance <= 0:
        return 0.0
    ramp_distance = speed * speed / acceleration
    if distance < ramp_distance:
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + speed / acceleration


def trapezoid_distance(elapsed: float, distance: float, speed: float, acceleration: float) -> float:
    """How far a rest-to-rest move of `distance` (see `trapezoid_time`) has gone after `elapsed` s."""
    total = trapezoid_time(distance, speed, acceleration)
    if elapsed <= 0 or distance <= 0:
        return 0.0
    if elapsed >= total:
        return distance
    peak = min(speed, math.sqrt(distance * acceleration))  # a short move never reaches `speed`
    ramp = peak / acceleration
    if elapsed < ramp:
        return 0.5 * acceleration * elapsed**2
    if elapsed <= total - ramp:
        return 0.5 * acceleration * ramp**2 + peak * (elapsed - ramp)
    remaining = total - elapsed
    return distance - 0.5 * acceleration * remaining**2


@dataclass(frozen=True)
class LinearMove:
    """A move in progress on the cell's clock: from `start` to `end` along a trapezoidal profile."""

    start: Pose
    end: Pose
    start_s: float
    speed: float
    acceleration: float

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.end.position - self.start.position))

    @property
    def end_s(self) -> float:
        return self.start_s + trapezoid_time(self.distance, self.speed, self.acceleration)

    def pose_at(self, t: float) -> Pose:
        if t >= self.end_s:
            return self.end
        if self.distance <= 0 or t <= self.start_s:
            return self.start
        fraction = trapezoid_distance(t - self.start_s, self.distance, self.speed, self.acceleration) / self.distance
        return self.end.with_position(self.start.position + fraction * (self.end.position - self.start.position))
