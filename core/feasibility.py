"""Physical checks of a recipe in the cell it will run in, before anything moves: every problem is
one line naming the file and the field."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cameras import WINDOW_MARGIN_PX, project
from core.cell_config import CameraConfig, CellConfig
from core.errors import CellError
from core.geometry import MM, Vector
from core.plan import CyclePlan, plan_for
from core.recipe import Pin, Recipe, pad_centres_on_board

ProblemSink = Callable[..., None]  # (field, message, path=the recipe's)


@dataclass(frozen=True)
class Problem:
    path: Path
    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.field}: {self.message}"


class InfeasibleRecipe(CellError):
    """A recipe that cannot run in this cell; one line per problem."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("\n".join(str(problem) for problem in problems))


def search_reach_mm(recipe: Recipe) -> float:
    """How far from the nominal hole an attempt may start: the servo's largest correction, then a
    spiral around the servoed position."""
    return recipe.servo.max_correction_mm + recipe.spiral.search_radius_mm


def check_recipe_in_cell(
    recipe: Recipe,
    recipe_path: Path,
    cell: CellConfig,
    cell_path: Path,
    neighbours: Mapping[Path, Recipe] | None = None,
) -> list[Problem]:
    """Everything that would make the recipe move the arm somewhere it must not go, insert where it
    cannot, or servo on what the cameras cannot see. `neighbours`: the other components on the board."""
    problems: list[Problem] = []

    def problem(field: str, message: str, path: Path = recipe_path) -> None:
        problems.append(Problem(path, field, message))

    tilt = math.degrees(math.acos(float(np.clip(-np.asarray(recipe.target.insertion_direction)[2], -1.0, 1.0))))
    if tilt > cell.workspace.max_insertion_tilt_deg:
        problem(
            "target.insertion_direction",
            f"{list(recipe.target.insertion_direction)} is {tilt:.0f} deg from into the board (0, 0, -1); "
            f"the cell allows {cell.workspace.max_insertion_tilt_deg:g} deg (workspace.max_insertion_tilt_deg in {cell_path})",
        )
        return problems  # every pose below is built along that direction
    if not _check_outline(recipe, cell, problem):
        return problems  # off the board, everything else is off too
    plan = plan_for(recipe, cell)
    _check_reach(recipe, plan, cell, cell_path, problem)
    for camera in cell.cameras:
        _check_camera(recipe, plan, camera, cell_path, problem)
    _check_neighbours(recipe, neighbours or {}, problem)
    return problems


def require_feasible(
    recipe: Recipe, recipe_path: Path, cell: CellConfig, cell_path: Path, neighbours: Mapping[Path, Recipe] | None = None
) -> None:
    problems = check_recipe_in_cell(recipe, recipe_path, cell, cell_path, neighbours)
    if problems:
        raise InfeasibleRecipe(problems)


def _check_outline(recipe: Recipe, cell: CellConfig, problem: ProblemSink) -> bool:
    half_x, half_y = cell.board.size_mm[0] / 2, cell.board.size_mm[1] / 2
    for index, (pin, (x, y)) in enumerate(zip(recipe.pins, pad_centres_on_board(recipe), strict=True)):
        r = pin.pad_diameter_mm / 2
        if abs(x) + r > half_x or abs(y) + r > half_y:
            problem(
                "target.board_position_mm",
                f"the pad of pins[{index}] at ({x:.2f}, {y:.2f}) mm is off the {cell.board.size_mm[0]:g} x "
                f"{cell.board.size_mm[1]:g} mm board (board frame, origin at its centre)",
            )
            return False
    return True


def _check_reach(recipe: Recipe, plan: CyclePlan, cell: CellConfig, cell_path: Path, problem: ProblemSink) -> None:
    reach = search_reach_mm(recipe) * MM
    deepest = plan.hover.position + plan.direction * (plan.hover_clearance_m + plan.probe_depth_m)
    edge = [plan.hover.position + reach * (math.cos(a) * plan.basis[0] + math.sin(a) * plan.basis[1]) for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
    checks: list[tuple[str, Vector]] = [
        ("feeder.pick_position_mm", plan.feeder_pick.position),
        ("feeder.approach_height_mm", plan.feeder_approach.position),
        ("target.board_position_mm", plan.above_hole.position),
        ("target.board_position_mm", deepest),
        *(("spiral.search_radius_mm", point) for point in edge),
    ]
    for field, point in checks:
        why = cell.workspace.outside(np.asarray(point) / MM)
        if why is not None:
            problem(field, f"the TCP would go to {_mm(point)}: {why} (workspace in {cell_path})")
            return
    why = cell.workspace.outside(cell.reject_position_mm)
    if why is not None:
        problem("reject_position_mm", why, cell_path)


def _check_camera(recipe: Recipe, plan: CyclePlan, camera: CameraConfig, cell_path: Path, problem: ProblemSink) -> None:
    from core.crops import crop_centre, crop_corners, crop_geometry, crop_window

    k = camera.intrinsics
    centre = crop_centre(recipe, plan)
    try:
        geometry = crop_geometry(camera, centre, plan.direction, recipe.servo.crop_size_px, recipe.servo.crop_span_mm * MM)
        window = crop_window(camera, centre, geometry)
    except ValueError as exc:
        problem("target.board_position_mm", f"camera {camera.name} ({cell_path}): {exc}")
        return
    corners = crop_corners(camera, centre, geometry)
    pin = recipe.servo.crop_pin
    looked_at = ("the hole", plan.hole, "target.board_position_mm") if pin is None else (f"pins[{pin}]'s hole", centre, "servo.crop_pin")
    for label, point, field in [looked_at, *(("the crop's corner", c, "servo.crop_span_mm") for c in corners)]:
        (u, v), _ = _projection(camera, point)
        if not (0 <= u < k.width and 0 <= v < k.height):
            problem(field, f"{label} at {_mm(point)} is outside camera {camera.name}'s sensor (pixel {u:.0f}, {v:.0f})")
            return
        inside = (window.x0 + WINDOW_MARGIN_PX <= u <= window.x0 + window.width - WINDOW_MARGIN_PX
                  and window.y0 + WINDOW_MARGIN_PX <= v <= window.y0 + window.height - WINDOW_MARGIN_PX)
        if not inside:
            problem(field, f"{label} falls outside camera {camera.name}'s {window.width} px readout window "
                           f"(pixel {u:.0f}, {v:.0f}; window_px in {cell_path})")
            return
    origin = (0.0, 0.0) if pin is None else recipe.pins[pin].position_mm

    def reach(candidate: Pin) -> float:  # how far from the crop's centre its pad reaches, per axis
        return max(abs(c - o) for c, o in zip(candidate.position_mm, origin, strict=True)) + candidate.pad_diameter_mm / 2

    shown = [i for i, candidate in enumerate(recipe.pins) if reach(candidate) <= recipe.servo.crop_span_mm / 2]
    if not shown:
        nearest = min(reach(candidate) for candidate in recipe.pins)
        problem("servo.crop_span_mm", f"{recipe.servo.crop_span_mm:g} mm shows no pin with its pad "
                                      f"(the nearest needs {2 * nearest:.2f} mm)")


def _check_neighbours(recipe: Recipe, neighbours: Mapping[Path, Recipe], problem: ProblemSink) -> None:
    """No start position within the search's reach may put a pin into another component's hole (the
    part would insert one footprint off). Its own holes are no risk: a translation of a finite set of
    holes onto itself is no translation."""
    reach = search_reach_mm(recipe)
    own = [(np.array(centre), pin) for pin, centre in zip(recipe.pins, pad_centres_on_board(recipe), strict=True)]
    foreign = [
        (np.array(centre), pin, path, other)
        for path, other in neighbours.items() if other.name != recipe.name
        for pin, centre in zip(other.pins, pad_centres_on_board(other), strict=True)
    ]
    for index, (centre, pin) in enumerate(own):
        for hole, hole_pin, path, other in foreign:
            clearance = (hole_pin.hole_diameter_mm - 2 * pin.envelope_radius_mm) / 2
            distance = float(np.linalg.norm(hole - centre))
            if distance < reach + max(clearance, 0.0):
                problem(
                    "spiral.search_radius_mm",
                    f"pins[{index}] can reach a hole of '{other.name}' ({path}) {distance:.2f} mm away: the search "
                    f"reaches {reach:g} mm (servo.max_correction_mm + spiral.search_radius_mm)",
                )
                return


def _projection(camera: CameraConfig, point: Vector) -> tuple[Vector, float]:
    try:
        return project(camera, point)
    except ValueError:
        return np.array([-1.0, -1.0]), 0.0


def _mm(point: Vector) -> str:
    return "(" + ", ".join(f"{v / MM:.1f}" for v in np.asarray(point)) + ") mm"
