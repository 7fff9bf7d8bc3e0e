"""Backend registry: name -> (config model, factory), imported lazily so vendor SDKs load on use."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from core.backend import BackendFactory, BackendRequest, CellBackend, DescribesBoard
from core.board_job import BoardJob
from core.cell_config import CellConfig
from core.config_loading import validation_error_to_config_error
from core.errors import ConfigError
from core.feasibility import InfeasibleRecipe, Problem, check_recipe_in_cell
from core.occlusion import check_insertion_order
from core.recipe import Recipe, check_board_layout


@dataclass(frozen=True)
class BackendEntry:
    config_model: str  # "module:attribute"
    factory: str


REGISTRY: dict[str, BackendEntry] = {
    "sim": BackendEntry("sim.config:SimBackendConfig", "sim.backend:create_sim_backend"),
    "ur": BackendEntry("ur.config:URBackendConfig", "ur.backend:create_ur_backend"),
}


def register_backend(name: str, config_model: str, factory: str) -> None:
    REGISTRY[name] = BackendEntry(config_model, factory)


def _resolve(reference: str) -> Any:
    module_name, attribute = reference.split(":")
    return getattr(importlib.import_module(module_name), attribute)


def backend_settings(cell: CellConfig, cell_path: Path) -> pydantic.BaseModel:
    """Validate the cell config's `backend` section with the chosen backend's own model."""
    name = cell.backend_type
    if name not in REGISTRY:
        known = ", ".join(sorted(REGISTRY))
        raise ConfigError(cell_path, "backend.type", f"unknown backend '{name}' (known: {known})")
    model: type[pydantic.BaseModel] = _resolve(REGISTRY[name].config_model)
    try:
        return model.model_validate(cell.backend, context={"base_dir": cell_path.parent})
    except pydantic.ValidationError as exc:
        error = validation_error_to_config_error(cell_path, exc)
        field = f"backend.{error.field}" if error.field else "backend"
        raise ConfigError(cell_path, field, error.message) from None


def create_backend(
    cell: CellConfig, cell_path: Path, recipes: Mapping[Path, Recipe], rng: np.random.Generator,
    world_changes: tuple[str, ...] = (), whole_board: bool = False,
) -> CellBackend:
    """Validate the backend's section and build it with its own factory."""
    settings = backend_settings(cell, cell_path)
    factory: BackendFactory = _resolve(REGISTRY[cell.backend_type].factory)
    return factory(BackendRequest(cell, cell_path, settings, dict(recipes), rng, world_changes, whole_board))


def check_feasible(cell: CellConfig, cell_path: Path, recipes: Mapping[Path, Recipe], whole_board: bool = False) -> None:
    """Every physical check of each recipe in this cell, against the other components on the board
    (the job's, and those the backend's board carries unless the job is the `whole_board`); raises
    with one line per problem."""
    settings = backend_settings(cell, cell_path)
    board = settings.loaded_board_recipes() if isinstance(settings, DescribesBoard) and not whole_board else {}
    names = {recipe.name for recipe in recipes.values()}
    neighbours = {**{path: r for path, r in board.items() if r.name not in names}, **recipes}
    check_board_layout(neighbours)  # pads on top of each other first: the job's recipes are the ones blamed
    problems: list[Problem] = []
    for path, recipe in recipes.items():
        problems += check_recipe_in_cell(recipe, path, cell, cell_path, neighbours)
    if problems:
        raise InfeasibleRecipe(problems)


def check_job_feasible(job_path: Path, job: BoardJob, recipes: Mapping[Path, Recipe], cell: CellConfig, cell_path: Path) -> None:
    """Every physical check of a board job's components on its board, and no component hidden from a
    camera by one inserted before it."""
    job_cell = cell.model_copy(update={"board": job.board})
    check_feasible(job_cell, cell_path, recipes, whole_board=True)
    problems = check_insertion_order(job_path, list(recipes.values()), job_cell)
    if problems:
        raise InfeasibleRecipe(problems)
