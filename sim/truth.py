"""The simulator's hidden truth: what the real cell differs by from its nominal calibration."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.cell_config import CellConfig
from core.geometry import MM, Pose, rotation_from_axis_angle, rotation_z
from core.recipe import Recipe
from sim.config import Lighting, Uncertainty


@dataclass(frozen=True)
class BoardTruth:
    cell_from_board: Pose
    hole_errors: dict[str, NDArray[np.float64]]  # per recipe: (n_pins, 2) metres, board frame


@dataclass(frozen=True)
class LightingTruth:
    ambient: float
    key: float
    tint: tuple[float, float, float]


def sample_board(cell: CellConfig, recipes: Sequence[Recipe], u: Uncertainty, rng: np.random.Generator) -> BoardTruth:
    nominal = cell.board.cell_from_board()
    shift = np.append(rng.normal(0.0, u.board_translation_std_mm * MM, size=2), 0.0)
    yaw = math.radians(rng.normal(0.0, u.board_yaw_std_deg))
    true_pose = Pose(nominal.position + shift, nominal.rotation @ rotation_z(yaw))
    errors = {
        recipe.name: rng.normal(0.0, u.hole_position_std_mm * MM, size=(len(recipe.pins), 2)) for recipe in recipes
    }
    return BoardTruth(true_pose, errors)


def sample_in_hand(u: Uncertainty, rng: np.random.Generator) -> Pose:
    """Where the part sits relative to the TCP after a grasp (nominally: exactly at the TCP)."""
    offset = np.append(rng.normal(0.0, u.in_hand_offset_std_mm * MM, size=2), 0.0)
    return Pose(offset, rotation_z(math.radians(rng.normal(0.0, u.in_hand_yaw_std_deg))))


def sample_camera(calibrated: Pose, u: Uncertainty, rng: np.random.Generator) -> Pose:
    shift = rng.normal(0.0, u.camera_position_std_mm * MM, size=3)
    axis = rng.normal(size=3)
    angle = math.radians(rng.normal(0.0, u.camera_rotation_std_deg))
    return Pose(calibrated.position + shift, rotation_from_axis_angle(axis, angle) @ calibrated.rotation)


def sample_lighting(lighting: Lighting, rng: np.random.Generator) -> LightingTruth:
    tint = 1.0 + rng.uniform(-lighting.color_jitter, lighting.color_jitter, size=3)
    return LightingTruth(
        ambient=float(rng.uniform(*lighting.ambient_range)),
        key=float(rng.uniform(*lighting.key_light_range)),
        tint=(float(tint[0]), float(tint[1]), float(tint[2])),
    )


def sample_lead_tips(recipe: Recipe, u: Uncertainty, rng: np.random.Generator) -> NDArray[np.float64] | None:
    """Each lead tip's in-plane offset (n_pins, 2) metres of a newly grasped part; None when the
    component's leads are taken as straight (no draw, so the world's other draws stay as they were)."""
    std = u.lead_tip_std_m(recipe.name)
    if std <= 0:
        return None
    return rng.normal(0.0, std, size=(len(recipe.pins), 2))
