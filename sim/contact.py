"""Insertion success from geometry: does every pin lie within its hole's clearance?"""

from __future__ import annotations

import numpy as np

from core.geometry import MM, Pose, Vector, project_inplane
from core.plan import board_from_component
from core.recipe import Recipe


def pin_axes(recipe: Recipe, tip_offsets: Vector | None = None) -> Vector:
    """Pin centres in the component frame (metres, on the body's bottom plane); with `tip_offsets`
    ((n_pins, 2) metres, in-plane), where each lead's tip really is (a bent or splayed lead)."""
    axes = np.array([[pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0] for pin in recipe.pins])
    if tip_offsets is not None:
        axes[:, :2] += tip_offsets
    return axes


def hole_centres(recipe: Recipe, cell_from_board: Pose, hole_errors: Vector) -> Vector:
    """Hole centres on the board surface in the cell frame, including per-hole errors (metres)."""
    local = board_from_component(recipe).apply(pin_axes(recipe))
    local[:, :2] += hole_errors
    return cell_from_board.apply(local)


def pins_fit(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, tip_offsets: Vector | None = None
) -> bool:
    """True when, sliding the part along `direction`, every pin's tip enters its hole."""
    pins = cell_from_part.apply(pin_axes(recipe, tip_offsets))
    for pin, pin_centre, hole in zip(recipe.pins, pins, holes, strict=True):
        offset = project_inplane(pin_centre - hole, direction)
        hole_radius = pin.hole_diameter_mm * MM / 2
        if pin.shape == "round":
            if np.linalg.norm(offset) > hole_radius - pin.size_mm * MM / 2:
                return False
            continue
        half = pin.size_mm * MM / 2
        corners = np.array([[half, half, 0.0], [half, -half, 0.0], [-half, half, 0.0], [-half, -half, 0.0]])
        corners_cell = corners @ cell_from_part.rotation.T
        for corner in corners_cell:
            if np.linalg.norm(project_inplane(offset + corner, direction)) > hole_radius:
                return False
    return True


def centering_correction(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, tip_offsets: Vector | None = None
) -> Vector:
    """In-plane TCP translation that moves the pin tips' centroid onto the holes' centroid."""
    pins = cell_from_part.apply(pin_axes(recipe, tip_offsets))
    return project_inplane(holes.mean(axis=0) - pins.mean(axis=0), direction)
