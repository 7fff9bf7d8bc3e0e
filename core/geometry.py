"""Rigid poses and in-plane geometry. Internal units are metres (as robot controllers use)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]
MM = 1e-3


def rotation_z(angle_rad: float) -> Vector:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_axis_angle(axis: Vector, angle_rad: float) -> Vector:
    axis = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(axis)
    if norm < 1e-12 or abs(angle_rad) < 1e-15:
        return np.eye(3)
    k = axis / norm
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * kx + (1 - math.cos(angle_rad)) * kx @ kx


def quaternion_wxyz_to_matrix(q: tuple[float, float, float, float] | Vector) -> Vector:
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion_wxyz(r: Vector) -> Vector:
    m = np.asarray(r, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.array(q)
    return quat if quat[0] >= 0 else -quat


@dataclass(frozen=True)
class Pose:
    """A rigid transform: maps points of the child frame into the parent frame."""

    position: Vector = field(default_factory=lambda: np.zeros(3))
    rotation: Vector = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=float).reshape(3, 3))

    @staticmethod
    def from_xyz_yaw(position: Vector | tuple[float, float, float], yaw_rad: float) -> Pose:
        return Pose(np.asarray(position, dtype=float), rotation_z(yaw_rad))

    def __matmul__(self, other: Pose) -> Pose:
        return Pose(self.rotation @ other.position + self.position, self.rotation @ other.rotation)

    def apply(self, points: Vector) -> Vector:
        return np.asarray(points, dtype=float) @ self.rotation.T + self.position

    def inverse(self) -> Pose:
        rt = self.rotation.T
        return Pose(-rt @ self.position, rt)

    def with_position(self, position: Vector) -> Pose:
        return Pose(position, self.rotation)

    def as_matrix(self) -> Vector:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.position
        return m


def inplane_basis(direction: Vector) -> tuple[Vector, Vector]:
    """Two orthonormal vectors spanning the plane normal to an insertion direction."""
    axis = np.asarray(direction, dtype=float)
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = helper - axis * (helper @ axis)
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    return a, b


def project_inplane(vector: Vector, direction: Vector) -> Vector:
    axis = np.asarray(direction, dtype=float)
    axis = axis / np.linalg.norm(axis)
    v = np.asarray(vector, dtype=float)
    return v - np.outer(v @ axis, axis).reshape(v.shape) if v.ndim > 1 else v - (v @ axis) * axis


def inplane_distance(vector: Vector, direction: Vector) -> float:
    """Length of a vector's part normal to `direction` (metres in, metres out)."""
    return float(np.linalg.norm(project_inplane(vector, direction)))


def sample_disc(rng: np.random.Generator, radius: float) -> Vector:
    """A point uniformly distributed in a disc of the given radius (2-vector)."""
    r = radius * math.sqrt(rng.uniform())
    theta = rng.uniform(0.0, 2 * math.pi)
    return np.array([r * math.cos(theta), r * math.sin(theta)])
