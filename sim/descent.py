"""A guarded descent as the controller executes it: one linear move per leg of `core.probing`
(into a slower leg without a stop, a faster one from rest), and the arm's speed and time along it,
where a stubbed lead's force crosses the threshold and peaks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.backend import Descent
from core.probing import legs_of


@dataclass(frozen=True)
class Segment:
    start_m: float
    end_m: float
    speed_m_s: float


def segments(total_m: float, approach_m_s: float, descent: Descent | None) -> list[Segment]:
    return [Segment(*leg) for leg in legs_of(descent, total_m, approach_m_s)]


STEP_M = 2e-6


class DescentProfile:
    """Where the arm is how fast along a descent: each leg's speed, reached and left at `accel`; a
    slower leg commanded before the last has ended (one move replacing the other, no stop between),
    a faster one at the boundary, where the last has stopped; from rest at the start to rest at the end."""

    def __init__(self, moves: list[Segment], accel: float) -> None:
        total = moves[-1].end_m
        self.x = np.linspace(0.0, total, max(int(total / STEP_M), 2) + 1)
        limit = np.full_like(self.x, max(move.speed_m_s for move in moves))
        for move in moves:  # a point two legs share goes at the slower
            inside = (self.x >= move.start_m) & (self.x <= move.end_m)
            limit[inside] = np.minimum(limit[inside], move.speed_m_s)
        for before, after in zip(moves, moves[1:], strict=False):
            if after.speed_m_s > before.speed_m_s:  # a faster leg is commanded only at the boundary: the last one stops there
                limit[int(np.argmin(np.abs(self.x - before.end_m)))] = 0.0
        v2 = (limit**2).tolist()
        step = 2 * accel * float(self.x[1] - self.x[0])
        v2[0] = v2[-1] = 0.0
        for i in range(1, len(v2)):
            v2[i] = min(v2[i], v2[i - 1] + step)
        for i in range(len(v2) - 2, -1, -1):
            v2[i] = min(v2[i], v2[i + 1] + step)
        self.v = np.sqrt(np.asarray(v2))
        # each step at constant acceleration: 2 dx / (v0 + v1), and one from rest to rest (a leg that ends a step
        # from the start or from the end, before a faster one) half speeding up and half braking
        dx, both = np.diff(self.x), self.v[1:] + self.v[:-1]
        rest_to_rest = 2.0 * np.sqrt(dx / accel)
        steps = np.where(both > 0, 2.0 * dx / np.maximum(both, 1e-300), rest_to_rest)
        self.t = np.concatenate([[0.0], np.cumsum(np.minimum(steps, rest_to_rest))])

    def speed_at(self, x: float) -> float:
        return float(np.interp(x, self.x, self.v))

    def time_to(self, x: float) -> float:
        """From the descent's start until the arm passes `x` (or, at the end, stands there)."""
        return float(np.interp(x, self.x, self.t))
