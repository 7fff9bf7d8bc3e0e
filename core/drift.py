"""The drift monitor's rule: does the servoing model still fit the cell?

Every servoed insertion ends with a spiral search, which tells retrospectively how far the servoed
position was from a position that inserts (`offset_mm`, 0 when the first point inserted). With a
model whose per-axis validation error is s, the servoed position's in-plane error is about
Rayleigh-distributed, so the first point inserts (error within the clearance radius c) with
probability 1 - exp(-c^2 / (2 s^2)). Drift is declared over the last `window` servoed insertions
when the observed first-point rate falls below `min_first_point_ratio` times that prediction, or the
mean offset exceeds `max_mean_offset_mm`.

A provisional model is not expected to hit the first point, only to pay: to start the spiral nearer
the hole than the approach alone would have (`approach_offset_mm`, from the same insertions), and
within the provisional limit."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from core.recipe import Monitor


@dataclass(frozen=True)
class Observation:
    cycle: int
    offset_mm: float
    first_point: bool
    approach_offset_mm: float | None = None  # where the spiral would have started without servoing


@dataclass(frozen=True)
class Verdict:
    drift: bool
    observations: int
    first_point_rate: float | None
    expected_first_point_rate: float
    min_first_point_rate: float
    mean_offset_mm: float | None
    max_mean_offset_mm: float
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {key: (round(value, 5) if isinstance(value, float) else value) for key, value in asdict(self).items()}


def expected_first_point_rate(val_rmse_mm: float, insertion_tolerance_mm: float) -> float:
    clearance = insertion_tolerance_mm / 2
    if val_rmse_mm <= 0:
        return 1.0
    return 1.0 - math.exp(-(clearance**2) / (2 * val_rmse_mm**2))


def judge(
    observations: list[Observation], settings: Monitor, val_rmse_mm: float, insertion_tolerance_mm: float
) -> Verdict:
    recent = observations[-settings.window :]
    expected = expected_first_point_rate(val_rmse_mm, insertion_tolerance_mm)
    min_rate = settings.min_first_point_ratio * expected
    max_offset = settings.max_mean_offset_mm if settings.max_mean_offset_mm is not None else insertion_tolerance_mm / 4
    if not recent:
        return Verdict(False, 0, None, expected, min_rate, None, max_offset, "no servoed insertions yet")
    rate = sum(1 for o in recent if o.first_point) / len(recent)
    mean_offset = sum(o.offset_mm for o in recent) / len(recent)
    figures = f"first point {rate:.0%} (expected {expected:.0%}, limit {min_rate:.0%}), mean offset {mean_offset:.3f} mm (limit {max_offset:.3f} mm) over {len(recent)}"
    if len(recent) < settings.min_observations:
        return Verdict(False, len(recent), rate, expected, min_rate, mean_offset, max_offset, f"watching: {figures}")
    if rate < min_rate:
        return Verdict(True, len(recent), rate, expected, min_rate, mean_offset, max_offset, f"drift: {figures}")
    if mean_offset > max_offset:
        return Verdict(True, len(recent), rate, expected, min_rate, mean_offset, max_offset, f"drift: {figures}")
    return Verdict(False, len(recent), rate, expected, min_rate, mean_offset, max_offset, f"fits: {figures}")


def judge_prior(observations: list[Observation], settings: Monitor, limit_mm: float, margin_mm: float) -> Verdict:
    """The workspace's prior, on trial from its first servoed insertion: withdrawn at once when servoing
    left the part farther from where it went in than the provisional limit and than the arm's approach
    alone by more than `margin_mm` (it did harm, and its error on this component was only estimated
    from others; a search handed back to the approach starts within the arm's repeatability of it, which
    the margin keeps from counting); otherwise judged as any provisional model."""
    latest = observations[-1] if observations else None
    if (latest is not None and latest.approach_offset_mm is not None
            and latest.offset_mm > max(limit_mm, latest.approach_offset_mm + margin_mm)):
        return Verdict(True, len(observations[-settings.window :]), None, 0.0, 0.0, latest.offset_mm, limit_mm,
                       f"the prior left the part {latest.offset_mm:.3f} mm off, farther than the limit {limit_mm:.3f} mm and "
                       f"than the approach alone ({latest.approach_offset_mm:.3f} mm)")
    return judge_provisional(observations, settings, limit_mm)


def judge_provisional(observations: list[Observation], settings: Monitor, limit_mm: float) -> Verdict:
    """Withdraw a provisional model once it is seen not to pay: over at least `min_observations`
    of the last `window` servoed insertions, its mean offset is above `limit_mm`, or no smaller than
    the same insertions' mean offset without servoing."""
    recent = observations[-settings.window :]
    if not recent:
        return Verdict(False, 0, None, 0.0, 0.0, None, limit_mm, "no servoed insertions yet")
    rate = sum(1 for o in recent if o.first_point) / len(recent)
    mean_offset = sum(o.offset_mm for o in recent) / len(recent)
    paired = [o for o in recent if o.approach_offset_mm is not None]
    without = sum(o.approach_offset_mm or 0.0 for o in paired) / len(paired) if paired else None
    figures = f"mean offset {mean_offset:.3f} mm (limit {limit_mm:.3f} mm" + (
        f", without servoing {without:.3f} mm over the same {len(paired)})" if without is not None else ")") + f" over {len(recent)}"

    def verdict(drift: bool, word: str) -> Verdict:
        return Verdict(drift, len(recent), rate, 0.0, 0.0, mean_offset, limit_mm, f"{word}: {figures}")

    if len(recent) < settings.min_observations:
        return verdict(False, "watching")
    if mean_offset > limit_mm:
        return verdict(True, "too far")
    if without is not None and len(paired) >= settings.min_observations and mean_offset >= without:
        return verdict(True, "no nearer than without servoing")
    return verdict(False, "pays")
