"""Nominal poses for one component in one cell, from the recipe and the calibration alone."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from core.backend import CellBackend, InsertionAttempt
from core.cell_config import CellConfig, ProbePolicy
from core.geometry import MM, Pose, Vector, inplane_basis
from core.probing import ContactKnowledge
from core.recipe import Recipe


@dataclass(frozen=True)
class CyclePlan:
    """Where the controller believes things are. The true cell differs by unknown errors."""

    feeder_pick: Pose
    feeder_approach: Pose
    hole: Vector  # the nominal insertion point: the component origin on the board surface
    contact: Pose  # TCP when the pin tips touch the board at the nominal hole
    hover: Pose  # TCP `hover_clearance` above contact, where each attempt starts
    above_hole: Pose  # TCP at the cell's safe transit height above the hole
    reject: Pose
    direction: Vector  # insertion direction l in the cell frame
    basis: tuple[Vector, Vector]  # in-plane unit vectors normal to l
    hover_clearance_m: float
    probe_depth_m: float
    force_threshold_n: float
    pin_offsets: tuple[tuple[float, float], ...] = ()  # each pin's in-plane position from the component origin, in `basis` (m)
    transit_in_joint_space: bool = False  # the long moves as moveJ (the cell's motion.transit)
    gripper_open_m: float | None = None  # how wide the fingers open before a grasp and to release (None: fully)
    fine_zone_m: float = 0.0  # descents go at the transit speed until this far from their end (the cell's motion.fine_zone_mm)
    blend_m: float = 0.0  # lifts, transits and retracts blend into the next move this far from their end
    pose_time_uncertainty_s: float = 0.0  # how well a reported pose's instant is known (the cell's motion.pose_clock_uncertainty_s)
    contact_knowledge: ContactKnowledge = field(default_factory=lambda: ContactKnowledge(ProbePolicy()), compare=False)

    def attempt_at(self, backend: CellBackend, start: Pose) -> InsertionAttempt:
        """One guarded insertion attempt at `start` (a point at the hover height) with this component's
        probe parameters, its descent slowed through the band where the tips may touch as far as the
        contact asks (`core.probing`); once the part in the gripper has stubbed, the attempt starts
        lower, a hop above where it may touch. What it showed of the contact is kept for the next."""
        knowledge = self.contact_knowledge
        travel = knowledge.attempt_travel(self.hover_clearance_m)
        start = start.with_position(start.position + self.direction * (self.hover_clearance_m - travel))
        descent = knowledge.descent(travel, self.probe_depth_m, self.force_threshold_n, backend.contact_response())
        attempt = backend.attempt_insertion(start, self.direction, travel, self.probe_depth_m, self.force_threshold_n, descent)
        knowledge.observe(attempt, travel)
        return attempt

    def hover_with_offset(self, offset_2d: Vector) -> Pose:
        shift = offset_2d[0] * self.basis[0] + offset_2d[1] * self.basis[1]
        return self.hover.with_position(self.hover.position + shift)


def board_from_component(recipe: Recipe) -> Pose:
    """The component's origin on the board surface, in the board frame (nominal: as the recipe says)."""
    target = recipe.target
    return Pose.from_xyz_yaw(
        (target.board_position_mm[0] * MM, target.board_position_mm[1] * MM, 0.0), math.radians(target.board_rotation_deg)
    )


def probe_policy(recipe: Recipe, cell: CellConfig) -> ProbePolicy:
    """The cell's probing, with the recipe's own peak margin where it sets one."""
    margin = recipe.spiral.peak_margin_n
    return cell.probe if margin is None else cell.probe.model_copy(update={"peak_margin_n": margin})


def plan_for(recipe: Recipe, cell: CellConfig) -> CyclePlan:
    cell_from_board = cell.board.cell_from_board()
    target = recipe.target
    component = cell_from_board @ board_from_component(recipe)
    direction = cell_from_board.rotation @ np.asarray(target.insertion_direction)
    contact = component.with_position(component.position - direction * recipe.pin_length_mm * MM)
    hover = contact.with_position(contact.position - direction * target.hover_clearance_mm * MM)
    above = contact.with_position(contact.position - direction * cell.safe_height_mm * MM)
    feeder = recipe.feeder
    pick = Pose.from_xyz_yaw(np.asarray(feeder.pick_position_mm) * MM, math.radians(feeder.yaw_deg))
    approach = pick.with_position(pick.position + np.array([0.0, 0.0, feeder.approach_height_mm * MM]))
    reject = Pose(np.asarray(cell.reject_position_mm) * MM, component.rotation)
    return CyclePlan(
        feeder_pick=pick,
        feeder_approach=approach,
        hole=component.position,
        contact=contact,
        hover=hover,
        above_hole=above,
        reject=reject,
        direction=direction,
        basis=inplane_basis(direction),
        hover_clearance_m=target.hover_clearance_mm * MM,
        probe_depth_m=recipe.spiral.probe_depth_mm * MM,
        force_threshold_n=recipe.spiral.force_threshold_n,
        pin_offsets=_pin_offsets(recipe, component, inplane_basis(direction)),
        contact_knowledge=ContactKnowledge(probe_policy(recipe, cell)),
        transit_in_joint_space=cell.motion.transit == "joint",
        fine_zone_m=cell.motion.fine_zone_mm * MM,
        blend_m=cell.motion.blend_radius_mm * MM,
        pose_time_uncertainty_s=cell.motion.pose_clock_uncertainty_s,
        gripper_open_m=None if cell.gripper_clearance_mm is None else (recipe.body.grip_width_mm + cell.gripper_clearance_mm) * MM,
    )


def _pin_offsets(recipe: Recipe, component: Pose, basis: tuple[Vector, Vector]) -> tuple[tuple[float, float], ...]:
    in_cell = [component.rotation @ np.array([pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0]) for pin in recipe.pins]
    return tuple((float(v @ basis[0]), float(v @ basis[1])) for v in in_cell)
