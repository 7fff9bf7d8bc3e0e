"""The pose at an exposure's time, from a stream of timestamped poses (core/pose_stream.py)."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import MM, Pose, rotation_z
from core.pose_stream import PoseStream, PoseStreamError
from sim.motion import LinearMove

RATE_HZ = 500.0  # a UR e-series streams its pose at 500 Hz


def test_the_pose_at_an_exposure_follows_a_known_trapezoidal_move() -> None:
    start, end = Pose(np.array([0.4, 0.0, 0.03])), Pose(np.array([0.4012, -0.0007, 0.03]))
    move = LinearMove(start, end, start_s=10.0, speed=50 * MM, acceleration=800 * MM)
    stream = PoseStream()
    for t in np.arange(9.99, move.end_s + 0.01, 1.0 / RATE_HZ):
        stream.add(float(t), move.pose_at(float(t)))
    rng = np.random.default_rng(0)
    for t in rng.uniform(9.995, move.end_s + 0.005, 200):
        error = np.linalg.norm(stream.pose_at(float(t)).position - move.pose_at(float(t)).position)
        # between two samples 2 ms apart the trapezoid bends by at most a * dt^2 / 8 = 0.4 um
        assert error < 0.5e-6, (t, error)
    midway = move.start_s + (move.end_s - move.start_s) / 2
    assert np.allclose(stream.pose_at(midway).position, (start.position + end.position) / 2, atol=1e-6)


def test_rotation_is_interpolated_the_short_way_and_nothing_is_extrapolated() -> None:
    stream = PoseStream()
    stream.add(1.0, Pose(np.zeros(3), rotation_z(np.radians(170.0))))
    stream.add(1.002, Pose(np.array([0.001, 0.0, 0.0]), rotation_z(np.radians(-170.0))))
    halfway = stream.pose_at(1.001)
    assert np.allclose(halfway.rotation, rotation_z(np.pi), atol=1e-9), "across 180 degrees, not back through 0"
    assert np.allclose(halfway.position, [0.0005, 0.0, 0.0])
    with pytest.raises(PoseStreamError, match="no pose at 1.003000 s"):
        stream.pose_at(1.003)
    with pytest.raises(PoseStreamError, match="not after the last one"):
        stream.add(1.002, Pose())


def test_the_stream_keeps_only_its_horizon() -> None:
    stream = PoseStream(horizon_s=0.1)
    for k in range(100):
        stream.add(k * 0.002, Pose(np.array([k * 1e-5, 0.0, 0.0])))
    with pytest.raises(PoseStreamError):
        stream.pose_at(0.05)
    assert stream.pose_at(0.19).position[0] == pytest.approx(0.19 / 0.002 * 1e-5)
