from __future__ import annotations

import math

import numpy as np
import pytest

from core.servo_geometry import denormalize, error_direction, normalize, solve_inplane_error

DOWN = np.array([0.0, 0.0, -1.0])


def test_error_direction_by_hand() -> None:
    # camera on the -y side looking at the origin: v = (0, 1, -1); l x v = (0,0,-1) x (0,1,-1) = (1, 0, 0)
    u = error_direction(DOWN, np.array([0.0, -1.0, 1.0]), np.zeros(3))
    assert np.allclose(u, [1.0, 0.0, 0.0])
    # camera on the +x side: v = (-1, 0, -1); l x v = (0, 1, 0)
    u = error_direction(DOWN, np.array([1.0, 0.0, 1.0]), np.zeros(3))
    assert np.allclose(u, [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="looks along the insertion direction"):
        error_direction(DOWN, np.array([0.0, 0.0, 1.0]), np.zeros(3))


def test_normalization_round_trip_and_scale() -> None:
    # 0.5 mm at 250 mm depth, f = 8000 px, r = 128 px: y = 0.5e-3 * 8000 / (128 * 0.25) = 0.125
    assert normalize(0.5e-3, 8000.0, 128, 0.25) == pytest.approx(0.125)
    assert denormalize(0.125, 8000.0, 128, 0.25) == pytest.approx(0.5e-3)


def test_least_squares_recovers_the_error() -> None:
    u1, u2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    e = solve_inplane_error([u1, u2], [0.3, -0.2])
    assert np.allclose(e, [0.3, -0.2, 0.0])
    # two cameras 70 degrees apart, plus a third: exact scalars give the exact error
    true = np.array([0.12, -0.4, 0.0])
    directions = [np.array([math.cos(a), math.sin(a), 0.0]) for a in (0.2, 0.2 + math.radians(70), 2.5)]
    assert np.allclose(solve_inplane_error(directions, [float(d @ true) for d in directions]), true)
    with pytest.raises(ValueError, match="parallel"):
        solve_inplane_error([u1, -u1], [0.1, 0.2])
