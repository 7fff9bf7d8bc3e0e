from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry import MM, Pose, rotation_z
from core.recipe import load_recipe
from sim.contact import centering_correction, hole_centres, pins_fit
from tests.conftest import COMPONENTS

DOWN = np.array([0.0, 0.0, -1.0])
BOARD = Pose(np.array([0.4, 0.0, 0.02]))


def part_at(recipe_name: str, offset_mm: tuple[float, float], yaw_deg: float = 0.0):
    recipe = load_recipe(COMPONENTS / f"{recipe_name}.yaml")
    holes = hole_centres(recipe, BOARD, np.zeros((len(recipe.pins), 2)))
    origin = BOARD.apply(np.array([recipe.target.board_position_mm[0] * MM, recipe.target.board_position_mm[1] * MM, 0.0]))
    origin = origin + np.array([offset_mm[0] * MM, offset_mm[1] * MM, 0.003])
    return recipe, Pose(origin, rotation_z(math.radians(yaw_deg))), holes


@pytest.mark.parametrize("component", ["led", "c1", "c2", "dsub"])
def test_round_pins_fit_within_clearance_only(component: str) -> None:
    recipe, _, _ = part_at(component, (0, 0))
    half = recipe.insertion_tolerance_mm / 2
    for angle in np.linspace(0, 2 * math.pi, 12, endpoint=False):
        direction = (math.cos(angle), math.sin(angle))
        inside = part_at(component, (direction[0] * half * 0.98, direction[1] * half * 0.98))
        outside = part_at(component, (direction[0] * half * 1.02, direction[1] * half * 1.02))
        assert pins_fit(inside[0], inside[1], inside[2], DOWN)
        assert not pins_fit(outside[0], outside[1], outside[2], DOWN)


def test_square_pins_use_their_corners() -> None:
    recipe, _, _ = part_at("ph", (0, 0))
    pin = recipe.pins[0]
    hole_r = pin.hole_diameter_mm / 2
    # along the x axis a square pin fits until its flat side, diagonally until its corner, reaches the wall
    along_x = hole_r - pin.size_mm / 2  # slightly too far: corner (s/2, s/2) leaves the hole first
    corner_limit = math.sqrt(hole_r**2 - (pin.size_mm / 2) ** 2) - pin.size_mm / 2
    assert corner_limit < along_x
    ok = part_at("ph", (corner_limit * 0.99, 0))
    bad = part_at("ph", (corner_limit * 1.01, 0))
    assert pins_fit(ok[0], ok[1], ok[2], DOWN)
    assert not pins_fit(bad[0], bad[1], bad[2], DOWN)


def test_in_hand_rotation_narrows_the_fit() -> None:
    recipe, pose, holes = part_at("dsub", (0, 0))
    assert pins_fit(recipe, pose, holes, DOWN)
    # 9 pins spread over 11 mm: a 5 degree twist moves the outer pins ~0.5 mm, beyond the 0.3 mm clearance
    twisted = part_at("dsub", (0, 0), yaw_deg=5.0)
    assert not pins_fit(twisted[0], twisted[1], twisted[2], DOWN)


def test_centering_correction_points_at_the_holes() -> None:
    recipe, pose, holes = part_at("led", (0.3, -0.2))
    correction = centering_correction(recipe, pose, holes, DOWN)
    assert np.allclose(correction / MM, [-0.3, 0.2, 0.0], atol=1e-9)
    assert pins_fit(recipe, Pose(pose.position + correction, pose.rotation), holes, DOWN)
