"""A real cell's noise: where a move really ends, what the arm reports, what the sensor adds."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from core.geometry import Vector
from sim.config import ArmNoise, SensorNoise


def reached_position(commanded: Vector, arm: ArmNoise, rng: np.random.Generator) -> Vector:
    """Where a move to `commanded` ends: an isotropic normal scatter with the arm's repeatability."""
    return np.asarray(commanded, dtype=float) + rng.normal(0.0, arm.reached_std_m, size=3)


def reported_position(actual: Vector, arm: ArmNoise, rng: np.random.Generator) -> Vector:
    return np.asarray(actual, dtype=float) + rng.normal(0.0, arm.reported_pose_std_mm * 1e-3, size=3)


def add_sensor_noise(image: NDArray[np.uint8], sensor: SensorNoise, rng: np.random.Generator) -> NDArray[np.uint8]:
    """Shot noise and read noise (normal, in electrons) and 8-bit quantisation, with the rendered value
    taken as the mean signal of each pixel. The shot noise is the Poisson's normal approximation (its
    variance is the signal): one digital number is some 41 electrons at the IMX264's full well, where
    the two agree to well under a digital number, and it costs a fifth of the Poisson's draw."""
    if not sensor.enabled:
        return image
    per_dn = np.float32(sensor.electrons_per_dn)
    electrons = image.astype(np.float32) * per_dn
    spread = np.sqrt(electrons + np.float32(sensor.read_noise_e**2))
    electrons += spread * rng.standard_normal(size=image.shape, dtype=np.float32)
    return np.clip(np.rint(electrons / per_dn), 0, 255).astype(np.uint8)


def expected_noise_variance_dn(level_dn: float, sensor: SensorNoise) -> float:
    """Variance (in DN^2) that `add_sensor_noise` gives a pixel of mean `level_dn`, away from 0 and 255."""
    per_dn = sensor.electrons_per_dn
    return level_dn / per_dn + (sensor.read_noise_e / per_dn) ** 2 + 1.0 / 12.0
