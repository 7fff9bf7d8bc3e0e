"""A loopback world built from a cell config and a recipe: the board, hole and feeder where the
cell's nominal plan puts them, the hole off by a chosen amount (what the spiral has to find)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from core.cell_config import load_cell_config
from core.geometry import MM
from core.plan import plan_for
from core.recipe import load_recipe

DEFAULT_HOLE_OFFSET_MM = (0.22, -0.12)


def world_for(
    recipe_path: Path, cell_path: Path, hole_offset_mm: tuple[float, float] = DEFAULT_HOLE_OFFSET_MM,
    time_scale: float = 8.0, stiffness_n_per_mm: float = 20.0,
) -> dict[str, Any]:
    recipe = load_recipe(recipe_path)
    plan = plan_for(recipe, load_cell_config(cell_path))
    contact, pick = plan.contact.position, plan.feeder_pick.position
    return {
        "initial_tcp": [*map(float, plan.above_hole.position), math.pi, 0.0, 0.0],
        "board_z": float(contact[2]),  # the TCP height at which the pin tips touch the board
        "holes": [{"x": float(contact[0]) + hole_offset_mm[0] * MM, "y": float(contact[1]) + hole_offset_mm[1] * MM,
                   "radius": recipe.insertion_tolerance_mm / 2 * MM}],
        "feeders": [{"x": float(pick[0]), "y": float(pick[1]), "z": float(pick[2]), "radius": 0.002}],
        "stiffness_n_per_m": stiffness_n_per_mm * 1000.0,
        "protective_stop_force_n": 150.0,
        "time_scale": time_scale,
    }
