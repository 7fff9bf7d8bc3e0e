"""Helpers that build the real sim backend for tests (no mocks of the simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cell.running.backends import create_backend
from core.cell_config import load_cell_config
from core.plan import CyclePlan, plan_for
from core.recipe import Recipe, load_recipe
from sim.backend import SimBackend
from tests.conftest import COMPONENTS, SIM_CELL


def sim_backend(component: str = "led", cell_path: Path = SIM_CELL, seed: int = 0) -> tuple[SimBackend, Recipe, CyclePlan]:
    cell = load_cell_config(cell_path)
    recipe_path = COMPONENTS / f"{component}.yaml"
    recipe = load_recipe(recipe_path)
    backend = create_backend(cell, cell_path, {recipe_path: recipe}, np.random.default_rng(seed))
    assert isinstance(backend, SimBackend)
    return backend, recipe, plan_for(recipe, cell)
