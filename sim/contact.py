"""Insertion from geometry and a little mechanics: where each lead's tip lands against its hole, the
force the probe needs to guide the leads that land on a hole's edge, and what a stubbed lead bears."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.geometry import MM, Pose, Vector, project_inplane
from core.plan import board_from_component
from core.recipe import Pin, Recipe
from sim.tolerances import Contact


def pin_axes(recipe: Recipe, tip_offsets: Vector | None = None) -> Vector:
    """Pin centres in the component frame (metres, on the body's bottom plane); with `tip_offsets`
    ((n_pins, 2) metres, in-plane), where each lead's tip really is (a bent or splayed lead)."""
    axes = np.array([[pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0] for pin in recipe.pins])
    if tip_offsets is not None:
        axes[:, :2] += tip_offsets
    return axes


def pin_tips(recipe: Recipe, tip_offsets: Vector | None = None, length_deltas: Vector | None = None) -> Vector:
    """Each lead's tip in the component frame (metres): below the body by its length, where it really is."""
    tips = pin_axes(recipe, tip_offsets)
    lengths = np.array([pin.length_mm * MM for pin in recipe.pins])
    if length_deltas is not None:
        lengths = lengths + length_deltas
    tips[:, 2] = -lengths
    return tips


def hole_centres(recipe: Recipe, cell_from_board: Pose, hole_errors: Vector) -> Vector:
    """Hole centres on the board surface in the cell frame, including per-hole errors (metres)."""
    local = board_from_component(recipe).apply(pin_axes(recipe))
    local[:, :2] += hole_errors
    return cell_from_board.apply(local)


@dataclass(frozen=True)
class LeadGeometry:
    """A grasped part's leads as they really are (None: as drawn)."""

    tip_offsets: Vector | None = None  # (n_pins, 2) metres, in-plane, part frame
    length_deltas: Vector | None = None  # (n_pins,) metres


@dataclass(frozen=True)
class ProbeOutcome:
    inserted: bool
    guide_force_n: float  # what guiding the leads on the holes' edges took (inserted) or would have taken
    stubbed: int  # leads that landed outside their hole's edge break
    excess_mm: tuple[float, ...]  # per lead: how far its tip lands beyond the clearance (<= 0: free)


def lead_excess(pin: Pin, offsets: Vector, rotation: Vector, direction: Vector, hole_diameter: float) -> Vector:
    """How far (metres) a lead's tip at each in-plane `offsets` row (K, 3) from its hole's centre lies
    beyond the clearance: <= 0 it enters freely. A square pin is checked at its corners."""
    radius = hole_diameter / 2
    axis = np.asarray(direction, dtype=float) / float(np.linalg.norm(direction))
    flat = offsets - np.outer(offsets @ axis, axis)
    if pin.shape == "round":
        return np.linalg.norm(flat, axis=1) + pin.size_mm * MM / 2 - radius
    half = pin.size_mm * MM / 2
    corners = np.array([[half, half, 0.0], [half, -half, 0.0], [-half, half, 0.0], [-half, -half, 0.0]]) @ rotation.T
    corners = corners - np.outer(corners @ axis, axis)
    return np.max(np.linalg.norm(flat[:, None, :] + corners[None, :, :], axis=2), axis=1) - radius


def _second_moment_mm4(pin: Pin) -> float:
    side = pin.size_mm
    return math.pi * side**4 / 64 if pin.shape == "round" else side**4 / 12


def lateral_stiffness_n_per_m(pin: Pin, modulus_n_per_mm2: float, length_m: float) -> float:
    """A lead as a cantilever from the body: 3 E I / L^3."""
    length_mm = max(length_m / MM, 0.1)
    return 3 * modulus_n_per_mm2 * _second_moment_mm4(pin) / length_mm**3 * 1000.0  # N/mm -> N/m


def euler_load_n(pin: Pin, modulus_n_per_mm2: float, length_m: float) -> float:
    """Buckling load of a lead clamped in the body, its tip free to slide on the pad: pi^2 E I / (2 L)^2."""
    length_mm = max(length_m / MM, 0.1)
    return math.pi**2 * modulus_n_per_mm2 * _second_moment_mm4(pin) / (2 * length_mm) ** 2


def probe_many(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, contact: Contact, force_threshold_n: float,
    leads: LeadGeometry, hole_diameters: Vector | None, shifts: Vector,
) -> tuple[Vector, Vector, Vector, Vector]:
    """`probe` at the part shifted by each row of `shifts` (K, 3): (inserted, guide force, stubbed leads,
    excess per lead (K, n_pins) metres)."""
    tips = cell_from_part.apply(pin_tips(recipe, leads.tip_offsets, leads.length_deltas))
    modulus = contact.modulus_n_per_mm2(recipe.name)
    mu = contact.guide_friction
    wedge = (1 + mu) / (1 - mu)
    shifts = np.asarray(shifts, dtype=float).reshape(-1, 3)
    excess = np.zeros((len(shifts), len(recipe.pins)))
    force = np.zeros(len(shifts))
    stubbed = np.zeros(len(shifts), dtype=int)
    for index, (pin, tip, hole) in enumerate(zip(recipe.pins, tips, holes, strict=True)):
        diameter = pin.hole_diameter_mm * MM if hole_diameters is None else float(hole_diameters[index])
        excess[:, index] = lead_excess(pin, tip + shifts - hole, cell_from_part.rotation, direction, diameter)
        beyond = excess[:, index] > contact.chamfer_mm * MM
        stubbed += beyond
        guided = (excess[:, index] > 0) & ~beyond
        length = pin.length_mm * MM + (0.0 if leads.length_deltas is None else float(leads.length_deltas[index]))
        force += np.where(guided, lateral_stiffness_n_per_m(pin, modulus, length) * excess[:, index] * wedge, 0.0)
    inserted = (stubbed == 0) & (force <= force_threshold_n)
    return inserted, force, stubbed, excess


def probe(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, contact: Contact, force_threshold_n: float,
    leads: LeadGeometry | None = None, hole_diameters: Vector | None = None,
) -> ProbeOutcome:
    """One descent: every tip must land inside its hole or on its edge break, and guiding those on the
    edge (each lead bent by its excess, on a 45 degree edge with friction) must take no more axial
    force than the probe's threshold; otherwise the probe stops on the board."""
    inserted, force, stubbed, excess = probe_many(
        recipe, cell_from_part, holes, direction, contact, force_threshold_n, leads or LeadGeometry(), hole_diameters,
        np.zeros((1, 3)),
    )
    return ProbeOutcome(bool(inserted[0]), float(force[0]), int(stubbed[0]), tuple(float(e) / MM for e in excess[0]))


def success_region(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, contact: Contact, force_threshold_n: float,
    leads: LeadGeometry, hole_diameters: Vector | None, basis: tuple[Vector, Vector], reach_m: float, step_m: float,
) -> Vector:
    """In-plane TCP shifts (K, 3) within `reach_m` of where the part is, on a square grid of `step_m`,
    at which a descent inserts (the simulator's truth of the part as grasped; empty: it cannot go in)."""
    n = int(math.ceil(reach_m / step_m))
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    shifts = (i.reshape(-1, 1) * step_m) * basis[0] + (j.reshape(-1, 1) * step_m) * basis[1]
    inserted, *_ = probe_many(recipe, cell_from_part, holes, direction, contact, force_threshold_n, leads, hole_diameters, shifts)
    return shifts[np.asarray(inserted, dtype=bool)]


def pins_fit(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, tip_offsets: Vector | None = None
) -> bool:
    """True when, sliding the part along `direction`, every pin's tip enters its hole (the sharp test)."""
    return probe(recipe, cell_from_part, holes, direction, Contact(), math.inf, LeadGeometry(tip_offsets)).inserted


def centering_correction(
    recipe: Recipe, cell_from_part: Pose, holes: Vector, direction: Vector, leads: LeadGeometry | None = None
) -> Vector:
    """In-plane TCP translation that moves the pin tips' centroid onto the holes' centroid."""
    leads = leads or LeadGeometry()
    pins = cell_from_part.apply(pin_tips(recipe, leads.tip_offsets, leads.length_deltas))
    return project_inplane(holes.mean(axis=0) - pins.mean(axis=0), direction)
