"""The gate's confidence: an upper bound over held-out insertions, and one from servoed first-point hits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.drift import expected_first_point_rate
from core.error_estimate import Cluster, held_out_estimate, servoed_upper_mm


def views(*biases_and_scatter: tuple[float, float], crops: int = 100) -> list[Cluster]:
    """Camera views of held-out insertions, two per insertion, with these biases and scatters (mm)."""
    return [Cluster(i // 2, ("left", "right")[i % 2], crops, bias, bias**2 + scatter**2)
            for i, (bias, scatter) in enumerate(biases_and_scatter)]


def test_views_whose_biases_are_small_bound_the_error_near_its_figure() -> None:
    estimate = held_out_estimate(views((0.002, 0.02), (-0.003, 0.02), (0.001, 0.021), (0.0, 0.02)), 0.9)
    assert estimate.rmse_mm == pytest.approx(0.0204, abs=2e-4)
    assert estimate.upper_mm is not None and estimate.rmse_mm <= estimate.upper_mm < 0.022
    assert estimate.within(0.03) and (estimate.insertions, estimate.clusters) == (2, 4)


def test_the_same_figure_made_of_biases_is_known_far_less_well() -> None:
    scattered = held_out_estimate(views((0.0, 0.03), (0.0, 0.03), (0.0, 0.03), (0.0, 0.03)), 0.9)
    biased = held_out_estimate(views((0.03, 0.0), (-0.03, 0.0), (0.03, 0.0), (-0.03, 0.0)), 0.9)
    assert scattered.rmse_mm == pytest.approx(biased.rmse_mm) == pytest.approx(0.03)
    assert scattered.within(0.035)
    assert biased.upper_mm is not None and biased.upper_mm > 0.05 and not biased.within(0.05)
    assert "90% upper bound" in biased.describe() and "2 held-out insertions" in biased.describe()


def test_one_insertion_gives_no_bound_and_more_confidence_a_wider_one() -> None:
    single = held_out_estimate(views((0.001, 0.01), (0.002, 0.01)), 0.9)
    assert single.upper_mm is None and not single.within(1.0) and "no bound" in single.describe()
    six = views((0.02, 0.01), (0.01, 0.01), (-0.02, 0.01), (0.0, 0.01), (0.01, 0.01), (-0.01, 0.01))
    upper_90, upper_99 = held_out_estimate(six, 0.9).upper_mm, held_out_estimate(six, 0.99).upper_mm
    assert upper_90 is not None and upper_99 is not None and upper_90 < upper_99
    with pytest.raises(ValueError, match="confidence"):
        held_out_estimate(six, 1.0)


@pytest.mark.parametrize(("bias_std", "scatter_std"), [(0.025, 0.01), (0.01, 0.025)])
def test_the_bound_holds_its_confidence_on_views_that_differ_as_the_cells_do(bias_std: float, scatter_std: float) -> None:
    """Views whose error is mostly their own bias (as measured: docs/learning.md), or mostly scatter:
    the 90 % bound lies above the true RMSE in at least about 90 % of draws of two held-out insertions."""
    rng = np.random.default_rng(0)
    true_rmse = math.sqrt(bias_std**2 + scatter_std**2)
    draws, covered = 1000, 0
    for _ in range(draws):
        clusters = []
        for view in range(4):
            errors = rng.normal(0, bias_std) + rng.normal(0, scatter_std, 100)
            clusters.append(Cluster(view // 2, str(view % 2), 100, float(errors.mean()), float(np.mean(errors**2))))
        upper = held_out_estimate(clusters, 0.9).upper_mm
        covered += upper is not None and upper >= true_rmse
    assert 0.87 <= covered / draws <= 0.99


def test_servoed_hits_bound_the_error_by_the_first_point_rate_they_show() -> None:
    clearance = 0.1
    assert servoed_upper_mm(0, 0, clearance, 0.9) is None and servoed_upper_mm(0, 4, clearance, 0.9) is None
    ten = servoed_upper_mm(10, 10, clearance, 0.9)
    assert ten is not None
    # 10 of 10 rule out, at 90 %, a first-point rate below 0.1 ** (1/10): the error at which the rate is that
    assert expected_first_point_rate(ten, 2 * clearance) == pytest.approx(0.1 ** (1 / 10), rel=1e-6)
    twenty = servoed_upper_mm(20, 20, clearance, 0.9)
    with_misses = servoed_upper_mm(18, 20, clearance, 0.9)
    assert twenty is not None and with_misses is not None and twenty < ten < with_misses


def test_the_gates_two_looks_at_held_out_insertions_together_keep_its_confidence() -> None:
    """A model whose true error is at the threshold (views mostly bias, the hard case): the gate looks
    at its two held-out insertions, and, when that does not make it final but its figure is inside,
    again with the five insertions collected after it trained. Each look at 90 % would make such a
    model final in about 17 % of draws; at 95 % each, together at most about 10 %."""
    from core.servo_state import HELD_OUT_LOOKS

    rng = np.random.default_rng(1)
    bias_std, scatter_std = 0.025, 0.01
    threshold = math.sqrt(bias_std**2 + scatter_std**2)

    def view(index: int) -> Cluster:
        errors = rng.normal(0, bias_std) + rng.normal(0, scatter_std, 100)
        return Cluster(index // 2, str(index % 2), 100, float(errors.mean()), float(np.mean(errors**2)))

    def final_rate(confidence: float, draws: int = 1500) -> float:
        final = 0
        for _ in range(draws):
            held_out = [view(i) for i in range(4)]
            first = held_out_estimate(held_out, confidence)
            if first.within(threshold):
                final += 1
            elif first.rmse_mm <= threshold:
                final += held_out_estimate(held_out + [view(4 + i) for i in range(10)], confidence).within(threshold)
        return final / draws

    assert final_rate(0.9) > 0.14
    assert final_rate(1 - 0.1 / HELD_OUT_LOOKS) <= 0.11
