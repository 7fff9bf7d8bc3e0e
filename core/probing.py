"""A guarded descent whose peak force stays inside a margin whatever the contact's stiffness.

Once the leads stub, the force keeps rising until the arm has stopped: for the backend's detection
time at the descent's speed, and over its braking distance. Against a stack of stiffness k the peak
is the threshold plus k (v t_detect + v^2 / 2 a_brake). Far from the board the descent goes at its
usual speed; through the band where the tips may touch it goes at the speed that keeps that overshoot
within `probe.peak_margin_n` at the stiffness it expects. What the probes show is learnt per component:
the stack's stiffness (the force's rise over the travel after the threshold) and where the tips
touched (the same part in the same board touches where it touched before; across parts the band is
as wide as the touches scatter)."""

from __future__ import annotations

import logging
import math
import statistics
from dataclasses import dataclass, field
from typing import Any

from core.backend import ContactResponse, Descent, InsertionAttempt
from core.cell_config import ProbePolicy
from core.geometry import MM

logger = logging.getLogger(__name__)

MIN_TOUCHES_FOR_SPREAD = 5
REPEAT_SIGMAS = 5.0  # a band this many standard deviations of the arm's repeat touches wide, either side
REPEAT_WINDOW = 500
KEPT_TOUCHES = 200


def legs_of(descent: Descent | None, total_m: float, approach_m_s: float) -> list[tuple[float, float, float]]:
    """The descent's guarded moves as (start, end, speed) along the axis, empty ones dropped, the
    last ending at the full depth at the approach speed if the descent stops short of it."""
    legs, start = [], 0.0
    for until, speed in descent.legs if descent is not None else ():
        end = min(until, total_m)
        if end > start:
            legs.append((start, end, speed))
            start = end
    if start < total_m:
        legs.append((start, total_m, approach_m_s))
    return legs


def overshoot_m(speed_m_s: float, response: ContactResponse) -> float:
    """How far the arm goes on after the force crossed the threshold at `speed_m_s`."""
    return speed_m_s * response.detect_s + speed_m_s**2 / (2 * response.brake_m_s2)


def safe_speed_m_s(stiffness_n_per_m: float, margin_n: float, response: ContactResponse) -> float:
    """The fastest descent whose overshoot against `stiffness_n_per_m` adds at most `margin_n`."""
    a, t = response.brake_m_s2, response.detect_s
    speed = a * (-t + math.sqrt(t * t + 2 * margin_n / (stiffness_n_per_m * a)))
    return min(speed, response.approach_m_s)


@dataclass
class ContactKnowledge:
    """One component's contact as its probes showed it (mutable; one per component and run)."""

    policy: ProbePolicy
    stiffness_n_per_m: float | None = None  # the stiffest contact seen
    touches_m: list[float] = field(default_factory=list)  # per part: where its tips first touched, from the nominal
    part_touches_m: list[float] = field(default_factory=list)  # the part in the gripper now, each stub's
    part_peaks_n: list[float] = field(default_factory=list)  # each attempt's peak force, the part in the gripper now
    repeat_deviations_m: list[float] = field(default_factory=list)  # a stub's touch from the same part's earlier ones

    @property
    def part_touch_m(self) -> float | None:
        return statistics.fmean(self.part_touches_m) if self.part_touches_m else None

    def new_part(self) -> None:
        if self.part_touch_m is not None:
            self.touches_m.append(self.part_touch_m)
        self.part_touches_m = []
        self.part_peaks_n = []

    def expected_stiffness(self) -> float:
        bound = self.policy.max_stiffness_n_per_mm * 1000.0
        return bound if self.stiffness_n_per_m is None else self.stiffness_n_per_m

    def touch_band(self) -> tuple[float, float]:
        """Where (from the nominal contact, metres along the axis) this part's tips may touch."""
        gap = self.policy.touch_gap_mm * MM
        if len(self.repeat_deviations_m) >= MIN_TOUCHES_FOR_SPREAD:  # the arm's repeatability as the stubs showed it
            gap = max(gap, REPEAT_SIGMAS * math.sqrt(statistics.fmean(d * d for d in self.repeat_deviations_m)))
        part = self.part_touch_m
        if part is not None:
            return part - gap, part + gap
        if len(self.touches_m) >= MIN_TOUCHES_FOR_SPREAD:
            centre = statistics.median(self.touches_m)
            half = max(3 * statistics.pstdev(self.touches_m), max(abs(t - centre) for t in self.touches_m)) + gap
            return centre - half, centre + half
        half = self.policy.touch_window_mm * MM
        return -half, half

    def attempt_travel(self, hover_travel_m: float) -> float:
        """How far the next attempt's tips start above the nominal contact: the hover's travel, or,
        once this part has stubbed, `policy.hop_mm` above the top of the band where it may touch."""
        if self.policy.hop_mm is None or self.part_touch_m is None:
            return hover_travel_m
        low, _ = self.touch_band()
        return min(hover_travel_m, max(0.0, self.policy.hop_mm * MM - low))

    def descent(self, travel_m: float, depth_m: float, threshold_n: float, response: ContactResponse) -> Descent | None:
        """The descent of the next attempt (None: the approach speed is safe all the way): the
        approach to where the tips may first touch; through the band where they may touch, the speed
        safe against the stiffest contact expected; past it, a contact still below the threshold is
        softer the farther it is, so the speed rises leg by leg (each leg twice as far past the band
        as the last) until the approach speed is safe."""
        margin = self.policy.peak_margin_n
        stiffness = self.expected_stiffness()
        if not self.policy.slow_near_contact or safe_speed_m_s(stiffness, margin, response) >= response.approach_m_s:
            return None
        total = travel_m + depth_m
        low, high = self.touch_band()
        band_start, band_end = min(max(travel_m + low, 0.0), total), min(max(travel_m + high, 0.0), total)
        legs = [(band_start, response.approach_m_s), (band_end, safe_speed_m_s(stiffness, margin, response))]
        # A leg that starts `beyond` past the band: a contact still below the threshold there is no
        # stiffer than threshold / beyond. The first ends where the stiffest crosses it.
        beyond, end = 0.0, threshold_n / stiffness
        while legs[-1][0] < total:
            speed = safe_speed_m_s(stiffness if beyond == 0 else min(stiffness, threshold_n / beyond), margin, response)
            if speed >= response.approach_m_s:
                break
            legs.append((min(band_end + end, total), speed))
            beyond, end = end, 2 * end
        if legs[-1][0] < total:
            legs.append((total, response.approach_m_s))
        merged: list[tuple[float, float]] = []
        for until, speed in legs:
            if merged and until <= merged[-1][0]:
                continue
            if merged and speed == merged[-1][1]:
                merged[-1] = (until, speed)
            else:
                merged.append((until, speed))
        return Descent(tuple(merged))

    def to_json(self, cell: str) -> dict[str, Any]:
        """What later runs in the same cell start from (the part in the gripper now counts as a touch)."""
        touches = self.touches_m + ([self.part_touch_m] if self.part_touch_m is not None else [])
        return {"cell": cell, "stiffness_n_per_m": self.stiffness_n_per_m, "touches_m": touches[-KEPT_TOUCHES:],
                "repeat_deviations_m": self.repeat_deviations_m[-REPEAT_WINDOW:]}

    def load(self, data: dict[str, Any], cell: str) -> bool:
        """Start from what an earlier run in this cell learnt (False: another cell's, ignored)."""
        if data.get("cell") != cell:
            return False
        stiffness = data.get("stiffness_n_per_m")
        self.stiffness_n_per_m = None if stiffness is None else float(stiffness)
        self.touches_m = [float(t) for t in data.get("touches_m", [])]
        self.repeat_deviations_m = [float(d) for d in data.get("repeat_deviations_m", [])]
        return True

    def observe(self, attempt: InsertionAttempt, travel_m: float) -> None:
        self.part_peaks_n.append(attempt.contact_force_n)
        if attempt.stiffness_n_per_m is not None:
            self.stiffness_n_per_m = max(self.stiffness_n_per_m or 0.0, attempt.stiffness_n_per_m)
        if attempt.touch_m is not None and not attempt.inserted:
            touch = attempt.touch_m - travel_m
            if self.part_touches_m:
                self.repeat_deviations_m.append(touch - statistics.fmean(self.part_touches_m))
                del self.repeat_deviations_m[:-REPEAT_WINDOW]
            self.part_touches_m.append(touch)
