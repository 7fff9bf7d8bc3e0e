from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from core.spiral import grid_spacing, spiral_offsets


@settings(max_examples=300, deadline=None)
@given(
    tolerance=st.floats(0.02, 0.5),
    radius_factor=st.floats(0.0, 12.0),
    target_fraction=st.floats(0.0, 1.0),
    angle=st.floats(0.0, 2 * math.pi),
)
def test_any_target_within_radius_is_hit(tolerance: float, radius_factor: float, target_fraction: float, angle: float) -> None:
    """The guarantee: a success disc of diameter `tolerance` centred within the radius contains an attempt."""
    radius = radius_factor * tolerance
    pattern = spiral_offsets(tolerance, radius)
    target = radius * target_fraction * np.array([math.cos(angle), math.sin(angle)])
    nearest = np.min(np.hypot(*(pattern - target).T))
    assert nearest <= tolerance / 2 + 1e-12


def test_a_disc_smaller_than_the_tolerance_can_be_missed() -> None:
    """The bound is tight: the centre of a grid triangle is tol/2 from its three corners."""
    tolerance = 0.1
    pattern = spiral_offsets(tolerance, 1.0)
    s = grid_spacing(tolerance)
    centroid = np.array([s / 2, s * math.sqrt(3) / 6])
    assert math.isclose(np.min(np.hypot(*(pattern - centroid).T)), tolerance / 2, rel_tol=1e-9)


def test_pattern_starts_at_the_estimate_and_grows_outwards() -> None:
    pattern = spiral_offsets(0.1, 1.0)
    distances = np.hypot(*pattern.T)
    assert np.allclose(pattern[0], 0.0)
    assert np.all(np.diff(distances) >= -1e-12)
    assert math.isclose(distances[1], grid_spacing(0.1))
    assert len(pattern) == len(np.unique(np.round(pattern, 12), axis=0))
    # isometric grid: six nearest neighbours at equal distance
    assert np.allclose(distances[1:7], grid_spacing(0.1))


def test_spacing_and_point_count() -> None:
    assert math.isclose(grid_spacing(0.1), 0.1 * math.sqrt(3) / 2)
    # points per area of a triangular grid: 2 / (sqrt(3) s^2)
    tolerance, radius = 0.1, 1.0
    expected = math.pi * (radius + tolerance / 2) ** 2 * 2 / (math.sqrt(3) * grid_spacing(tolerance) ** 2)
    assert abs(len(spiral_offsets(tolerance, radius)) - expected) / expected < 0.05


def test_the_pin_to_pin_shifts_that_align_most_pins_come_first_then_the_shorter() -> None:
    from core.spiral import pin_alias_shifts

    row = np.array([[0.0, 0.0], [2.54, 0.0], [5.08, 0.0], [7.62, 0.0]])
    shifts = pin_alias_shifts(row, radius=10.0)
    assert shifts.shape == (4, 2)
    assert sorted(map(tuple, np.round(shifts[:2], 6))) == [(-2.54, 0.0), (2.54, 0.0)], "three pins over holes"
    assert sorted(map(tuple, np.round(shifts[2:], 6))) == [(-5.08, 0.0), (5.08, 0.0)], "two"
    assert len(pin_alias_shifts(row, radius=3.0)) == 2, "none that leaves the search radius"
    back = pin_alias_shifts(row, radius=1.5, centre=np.array([2.4, 0.0]))
    assert np.allclose(back, [[-2.54, 0.0]]), "from an aim 2.4 mm off, only the shift back towards the approach"
    staggered = np.array([[0.0, 0.0], [2.77, 0.0], [1.385, 2.84], [4.155, 2.84]])  # a D-sub's two rows
    first = pin_alias_shifts(staggered, radius=5.0, limit=2)
    assert np.allclose(np.abs(first), [[2.77, 0.0], [2.77, 0.0]]), "along the rows: two pins over holes each way"
    assert len(pin_alias_shifts(np.array([[0.0, 0.0]]), radius=5.0)) == 0
