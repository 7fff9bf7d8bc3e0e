"""What a frame pair costs the simulator on this machine, each part of the published picture alone
and all together: the LED held above its hole, both cameras' crop windows, sensor noise included."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell.running.backends import backend_settings
from core.backend import BackendRequest
from core.cell_config import load_cell_config
from core.crops import servo_views
from core.errors import CellError
from core.plan import plan_for
from core.recipe import load_recipe
from sim.backend import create_sim_backend
from sim.config import SimBackendConfig

PLAIN: dict[str, object] = {"distortion": (0.0, 0.0, 0.0, 0.0, 0.0), "f_number": None, "shadows": False, "board_print": False}


@dataclass(frozen=True)
class RenderCost:
    variant: str
    ms_per_pair: float
    window_px: tuple[int, int]


def _variants(published: SimBackendConfig) -> dict[str, dict[str, object]]:
    optics = published.optics
    return {
        "none of it": PLAIN,
        "shadows": {**PLAIN, "shadows": optics.shadows},
        "depth of field": {**PLAIN, "f_number": optics.f_number},
        "distortion": {**PLAIN, "distortion": optics.distortion},
        "board print": {**PLAIN, "board_print": optics.board_print},
        "all of it": {},
    }


def measure_render_costs(recipe_path: Path, cell_path: Path, pairs: int, seed: int = 0) -> list[RenderCost]:
    cell = load_cell_config(cell_path)
    recipe = load_recipe(recipe_path)
    settings = backend_settings(cell, cell_path)
    if not isinstance(settings, SimBackendConfig):
        raise CellError(f"{cell_path}: backend.type is not sim; the render benchmark needs the simulator")
    plan = plan_for(recipe, cell)
    windows = servo_views(cell, recipe, plan).windows
    costs = []
    for variant, changes in _variants(settings).items():
        varied = settings.model_copy(update={"optics": settings.optics.model_copy(update=changes)})
        backend = create_sim_backend(BackendRequest(cell, cell_path, varied, {recipe_path: recipe}, np.random.default_rng(seed)))
        backend.connect()
        try:
            backend.move_linear(plan.feeder_pick)
            backend.gripper_close()
            backend.move_linear(plan.above_hole)
            backend.move_linear(plan.hover)
            backend.capture(windows)  # the first frame compiles the shaders
            started = time.perf_counter()
            for _ in range(pairs):
                backend.capture(windows)
            elapsed = time.perf_counter() - started
        finally:
            backend.disconnect()
        window = next(iter(windows.values()))
        costs.append(RenderCost(variant, round(elapsed / pairs * 1e3, 1), (window.width, window.height)))
    return costs
