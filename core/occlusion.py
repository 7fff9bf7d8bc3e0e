"""Does a component inserted earlier on the board hide a later component's hole from a camera?

The servo crops are cut around the nominal hole; a tall neighbour between a camera and that hole
fills the crop with its body, and a model trained on what is left has nothing to go on. Checked
from the recipes' bodies and the calibration alone, before a board job moves anything."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from core.cell_config import CellConfig
from core.feasibility import Problem
from core.geometry import MM, Pose, Vector
from core.plan import board_from_component, plan_for
from core.recipe import Recipe


def _body_frame(recipe: Recipe, cell: CellConfig) -> Pose:
    return cell.board.cell_from_board() @ board_from_component(recipe)


def _segment_hits_box(start: Vector, end: Vector, low: Vector, high: Vector) -> bool:
    """Slab test: does the segment start->end pass through the axis-aligned box [low, high]?"""
    direction = end - start
    t0, t1 = 0.0, 1.0
    for axis in range(3):
        if abs(direction[axis]) < 1e-12:
            if start[axis] < low[axis] or start[axis] > high[axis]:
                return False
            continue
        a, b = (low[axis] - start[axis]) / direction[axis], (high[axis] - start[axis]) / direction[axis]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 > t1:
            return False
    return True


def _crop_points(recipe: Recipe, cell: CellConfig) -> list[Vector]:
    """The crop's centre (the nominal hole, or `servo.crop_pin`'s) and the middles of its four edges, on the board."""
    from core.crops import crop_centre

    plan = plan_for(recipe, cell)
    centre = crop_centre(recipe, plan)
    half = recipe.servo.crop_span_mm * MM / 2
    a, b = plan.basis
    return [centre, *(centre + sign * half * axis for axis in (a, b) for sign in (-1.0, 1.0))]


def hidden_by(recipe: Recipe, neighbour: Recipe, cell: CellConfig, camera_position: Vector) -> int:
    """How many of the crop's five points `neighbour`'s body hides from a camera at `camera_position`."""
    body_frame = _body_frame(neighbour, cell)
    width, depth, height = (v * MM for v in neighbour.body.size_mm)
    low, high = np.array([-width / 2, -depth / 2, 0.0]), np.array([width / 2, depth / 2, height])
    camera = body_frame.inverse().apply(np.asarray(camera_position)[None, :])[0]
    hidden = 0
    for point in _crop_points(recipe, cell):
        local = body_frame.inverse().apply(np.asarray(point)[None, :])[0]
        if _segment_hits_box(camera, local, low, high):
            hidden += 1
    return hidden


def check_insertion_order(job_path: Path, recipes: Sequence[Recipe], cell: CellConfig) -> list[Problem]:
    """One problem per component whose crop a component inserted before it hides from a camera."""
    problems = []
    for index, recipe in enumerate(recipes):
        for earlier in recipes[:index]:
            for camera in cell.cameras:
                hidden = hidden_by(recipe, earlier, cell, camera.extrinsics.cell_from_camera().position)
                if hidden:
                    problems.append(Problem(
                        job_path, f"components[{index}]",
                        f"'{recipe.name}': '{earlier.name}', inserted before it, hides {'its hole' if hidden == 5 else 'part of its crop'} "
                        f"from camera '{camera.name}' ({hidden} of 5 crop points); insert '{recipe.name}' before '{earlier.name}'",
                    ))
    return problems
