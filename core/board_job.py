"""A board job: which board, which components in which order (each by its recipe), how many boards,
and what to do when a component fails for good on a board. Validated like the recipes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator

from core.cell_config import BoardPlacement
from core.config_loading import StrictModel, load_model
from core.errors import ConfigError
from core.recipe import Recipe, check_board_layout, load_recipe

FEEDER_CLEARANCE_MM = 5.0  # two feeders closer than this are one place for the gripper


class BoardJob(StrictModel):
    name: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")]
    description: str = ""
    board: BoardPlacement = Field(description="the board's top surface centre in the fixture, its yaw and outline")
    components: Annotated[list[Path], Field(min_length=1, description="recipes, in the order they are inserted")]
    boards: Annotated[int, Field(ge=1)] = 1
    on_component_failure: Literal["skip", "stop_board", "stop_job"] = Field(
        "skip", description="a component that fails for good on a board: go on without it, end that board, or end the job"
    )

    @field_validator("components")
    @classmethod
    def _relative_to_the_job_file(cls, value: list[Path], info: ValidationInfo) -> list[Path]:
        base = (info.context or {}).get("base_dir")
        return value if base is None else [path if path.is_absolute() else Path(base) / path for path in value]


def load_board_job(path: Path) -> tuple[BoardJob, dict[Path, Recipe]]:
    """The job and its recipes (in job order). Every problem names the job file and the field, or the
    recipe file that is wrong."""
    job = load_model(path, BoardJob, context={"base_dir": path.parent})
    recipes: dict[Path, Recipe] = {}
    seen: dict[str, int] = {}
    for index, recipe_path in enumerate(job.components):
        field = f"components[{index}]"
        if not recipe_path.is_file():
            raise ConfigError(path, field, f"no recipe at {recipe_path}")
        recipe = load_recipe(recipe_path)
        if recipe.name in seen:
            raise ConfigError(path, field, f"component '{recipe.name}' is already components[{seen[recipe.name]}]; "
                                           "a board takes each component once (give the other one its own name)")
        seen[recipe.name] = index
        recipes[recipe_path] = recipe
    _feeders_apart(path, list(recipes.values()))
    check_board_layout(recipes)
    return job, recipes


def _feeders_apart(path: Path, recipes: list[Recipe]) -> None:
    for i, a in enumerate(recipes):
        for j in range(i + 1, len(recipes)):
            b = recipes[j]
            distance = math.dist(a.feeder.pick_position_mm, b.feeder.pick_position_mm)
            if distance < FEEDER_CLEARANCE_MM:
                raise ConfigError(
                    path, f"components[{j}]",
                    f"'{b.name}' has no feeder of its own: its pick position is {distance:.1f} mm from '{a.name}''s",
                )


def is_board_job(path: Path) -> bool:
    """A YAML file with a `components` list at the top level (a recipe has `pins`)."""
    from core.config_loading import read_yaml_mapping

    try:
        data = read_yaml_mapping(path)
    except ConfigError:
        return False
    return "components" in data and "pins" not in data
