"""The drift monitor's decision rule (cell/drift.py)."""

from __future__ import annotations

import pytest

from core.drift import Observation, expected_first_point_rate, judge, judge_prior, judge_provisional
from core.recipe import Monitor

SETTINGS = Monitor(window=10, min_observations=5, min_first_point_ratio=0.6, recollect_insertions=5)
LED_TOLERANCE_MM = 0.2


def observations(hits: list[bool], offset_mm: float = 0.09) -> list[Observation]:
    return [Observation(i, 0.0 if hit else offset_mm, hit) for i, hit in enumerate(hits)]


def test_the_prediction_follows_the_validation_error() -> None:
    assert expected_first_point_rate(0.013, LED_TOLERANCE_MM) > 0.999
    assert expected_first_point_rate(0.1, LED_TOLERANCE_MM) == pytest.approx(1 - 2.718281828 ** -0.5, rel=1e-6)
    assert expected_first_point_rate(0.05, 0.2) > expected_first_point_rate(0.05, 0.1)


def test_no_verdict_before_enough_observations() -> None:
    verdict = judge(observations([False] * 4), SETTINGS, 0.013, LED_TOLERANCE_MM)
    assert not verdict.drift and verdict.observations == 4 and verdict.reason.startswith("watching")


def test_a_good_model_fits_and_occasional_misses_are_tolerated() -> None:
    verdict = judge(observations([True] * 7 + [False] + [True] * 2), SETTINGS, 0.013, LED_TOLERANCE_MM)
    assert not verdict.drift and verdict.first_point_rate == pytest.approx(0.9)


def test_too_few_first_point_hits_is_drift() -> None:
    verdict = judge(observations([True] * 5 + [False] * 5), SETTINGS, 0.013, LED_TOLERANCE_MM)
    assert verdict.drift and verdict.first_point_rate == pytest.approx(0.5) and verdict.min_first_point_rate > 0.59


def test_only_the_window_counts() -> None:
    old_misses_then_hits = observations([False] * 10 + [True] * 10)
    assert not judge(old_misses_then_hits, SETTINGS, 0.013, LED_TOLERANCE_MM).drift


def test_large_offsets_are_drift_even_when_the_first_point_often_hits() -> None:
    hits = [Observation(i, 0.0, True) for i in range(6)] + [Observation(6 + i, 0.4, False) for i in range(2)]
    verdict = judge(hits, SETTINGS, 0.013, LED_TOLERANCE_MM)
    assert verdict.first_point_rate == pytest.approx(0.75) and verdict.mean_offset_mm == pytest.approx(0.1)
    assert verdict.drift and verdict.max_mean_offset_mm == pytest.approx(LED_TOLERANCE_MM / 4)


def test_a_weak_model_is_expected_to_miss_more() -> None:
    hits = observations([True] * 5 + [False] * 5)
    assert judge(hits, SETTINGS, 0.013, LED_TOLERANCE_MM).drift
    assert not judge(hits, SETTINGS.model_copy(update={"max_mean_offset_mm": 0.1}), 0.09, LED_TOLERANCE_MM).drift


def test_the_recipe_rejects_a_window_smaller_than_its_minimum() -> None:
    with pytest.raises(ValueError, match="min_observations"):
        Monitor(window=3, min_observations=5)


def test_a_provisional_model_pays_only_when_it_starts_the_spiral_nearer_than_the_approach_alone() -> None:
    def servoed(offset_mm: float, without_mm: float | None, n: int = 5) -> list[Observation]:
        return [Observation(i, offset_mm, False, without_mm) for i in range(n)]

    assert not judge_provisional(servoed(0.2, 0.1, n=4), SETTINGS, 0.4).drift, "too few to judge"
    assert not judge_provisional(servoed(0.1, 0.5), SETTINGS, 0.4).drift
    verdict = judge_provisional(servoed(0.2, 0.15), SETTINGS, 0.4)
    assert verdict.drift and verdict.reason.startswith("no nearer than without servoing")
    assert judge_provisional(servoed(0.5, 1.0), SETTINGS, 0.4).reason.startswith("too far")
    assert not judge_provisional(servoed(0.2, None), SETTINGS, 0.4).drift, "no approach recorded: only the limit counts"


def test_the_prior_is_withdrawn_by_one_insertion_it_left_farther_off_than_the_limit_and_the_approach() -> None:
    margin = 0.05
    assert judge_prior([Observation(0, 0.5, False, 0.44)], SETTINGS, 0.4, margin).drift
    assert judge_prior([Observation(0, 0.1, True, 0.6), Observation(1, 0.5, False, 0.44)], SETTINGS, 0.4, margin).reason.startswith(
        "the prior left the part 0.500 mm off")
    assert not judge_prior([Observation(0, 0.5, False, 0.7)], SETTINGS, 0.4, margin).drift, "nearer than the approach alone"
    assert not judge_prior([Observation(0, 0.9312, False, 0.9306)], SETTINGS, 0.4, margin).drift, (
        "a search handed back to the approach starts within the arm's repeatability of it: not harm")
    assert not judge_prior([Observation(0, 0.35, False, 0.1)], SETTINGS, 0.4, margin).drift, "inside the limit"
    assert not judge_prior([Observation(0, 0.9, False, None)], SETTINGS, 0.4, margin).drift, "no approach recorded: the provisional rule"
    assert judge_prior([Observation(i, 0.9, False, None) for i in range(5)], SETTINGS, 0.4, margin).reason.startswith("too far")


def test_a_model_tracks_the_part_when_each_correction_after_a_move_is_at_most_half_the_one_before() -> None:
    from behaviors.servo import corrections_shrink

    def records(*norms: float) -> list[dict[str, float]]:
        return [{"correction_norm_mm": n} for n in norms]

    assert corrections_shrink(records(0.62, 0.036, 0.012), 0.05)
    assert corrections_shrink(records(0.3), 0.05) and corrections_shrink([], 0.05)
    assert not corrections_shrink(records(0.25, 0.15, 0.12), 0.05), "a gain of 0.4: it sees most of what it corrected"
    assert not corrections_shrink(records(0.56, 0.11, 0.17), 0.05), "growing again"
    assert corrections_shrink(records(0.08, 0.022, 0.018), 0.05), "below the noise, a ratio says nothing"
