"""Time taken by the robot: trapezoidal velocity profiles, as a UR arm's linear moves."""

from __future__ import annotations

import math


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move with bounded speed and acceleration."""
    if distance <= 0:
        return 0.0
    ramp_distance = speed * speed / acceleration
    if distance < ramp_distance:
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + speed / acceleration
