"""The arm's pose over time: timestamped samples of the reported TCP pose (a real arm streams them at
its control rate, 500 Hz on a UR e-series), and the pose at any instant between two of them, such as
the middle of a camera's exposure while the arm moves. Samples and queries are on the cell's clock."""

from __future__ import annotations

import bisect
import threading

import numpy as np

from core.errors import CellError
from core.geometry import Pose, matrix_to_quaternion_wxyz, quaternion_wxyz_to_matrix


class PoseStreamError(CellError):
    pass


def _slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly the same rotation: linear, renormalised
        q = q0 + fraction * (q1 - q0)
        return q / np.linalg.norm(q)
    angle = float(np.arccos(dot))
    return (np.sin((1 - fraction) * angle) * q0 + np.sin(fraction * angle) * q1) / np.sin(angle)


class PoseStream:
    """The last `horizon_s` seconds of reported TCP poses. One thread may add while another reads."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        self._horizon_s = horizon_s
        self._times: list[float] = []
        self._poses: list[Pose] = []
        self._lock = threading.Lock()

    def add(self, timestamp_s: float, pose: Pose) -> None:
        with self._lock:
            if self._times and timestamp_s <= self._times[-1]:
                raise PoseStreamError(f"pose stream: sample at {timestamp_s:.6f} s is not after the last one ({self._times[-1]:.6f} s)")
            self._times.append(timestamp_s)
            self._poses.append(pose)
            drop = bisect.bisect_left(self._times, timestamp_s - self._horizon_s)
            if drop:
                del self._times[:drop], self._poses[:drop]

    def pose_at(self, timestamp_s: float) -> Pose:
        """The pose at `timestamp_s`: position linear and rotation spherical between the samples
        around it. Outside the samples held it is not known (PoseStreamError), never extrapolated."""
        with self._lock:
            if not self._times or not self._times[0] <= timestamp_s <= self._times[-1]:
                span = f"{self._times[0]:.6f}-{self._times[-1]:.6f} s" if self._times else "no samples"
                raise PoseStreamError(f"pose stream: no pose at {timestamp_s:.6f} s (holds {span}); check the arm's and cameras' clocks")
            after = bisect.bisect_left(self._times, timestamp_s)
            if self._times[after] == timestamp_s:
                return self._poses[after]
            t0, t1 = self._times[after - 1], self._times[after]
            p0, p1 = self._poses[after - 1], self._poses[after]
        fraction = (timestamp_s - t0) / (t1 - t0)
        position = p0.position + fraction * (p1.position - p0.position)
        q = _slerp(matrix_to_quaternion_wxyz(p0.rotation), matrix_to_quaternion_wxyz(p1.rotation), fraction)
        return Pose(position, quaternion_wxyz_to_matrix(q))
