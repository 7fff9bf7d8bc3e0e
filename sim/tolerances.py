"""The simulated world's tolerances: how parts, boards, contact, the arm's structure and the cameras'
clocks differ from the drawing. A cell config takes them from a tolerance set
(`configs/cells/tolerances/`), beside its hardware profile; `scaled_tolerances` builds the sweep's worlds."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field

from core.config_loading import StrictModel
from core.geometry import MM

NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]


class Uncertainty(StrictModel):
    """Hidden errors the controller does not know (standard deviations unless named otherwise)."""

    board_translation_std_mm: NonNegative = 0.15
    board_yaw_std_deg: NonNegative = 0.05
    hole_position_std_mm: NonNegative = 0.005  # per hole and axis, on the board
    hole_diameter_std_mm: NonNegative = 0.0  # per hole: the finished (plated) diameter against the drawing
    in_hand_offset_std_mm: NonNegative = 0.15
    in_hand_yaw_std_deg: NonNegative = 0.15
    grasp_tilt_std_deg: NonNegative = 0.0  # about each in-plane axis: the leads' tips swing by length x tilt
    grasp_height_std_mm: NonNegative = 0.0  # along the insertion axis
    slip_per_stub_std_mm: NonNegative = 0.0  # in-plane shift of the part in the fingers at each stubbed attempt
    camera_position_std_mm: NonNegative = 1.0
    camera_rotation_std_deg: NonNegative = 0.2
    grasp_failure_probability: Annotated[float, Field(ge=0, le=1)] = 0.02
    # Part to part: where each lead's tip really is, in-plane from its nominal position (bent or
    # splayed leads), per grasped part, pin and axis; by component name, `default` for the rest.
    lead_tip_std_mm: dict[str, NonNegative] = Field(default_factory=lambda: {"default": 0.0})
    lead_length_std_mm: NonNegative = 0.0  # per lead, from the recipe's length
    lamp_direction_std_deg: NonNegative = 0.0  # the key lamp's direction, per board (the room around the cell)
    # Camera clocks: how far a frame's stamped exposure start is from the true one (per frame), and
    # how far the controller's estimate of the arm's clock is from the truth (per run).
    exposure_stamp_std_s: NonNegative = 0.0  # software trigger: the host stamps the command it sent
    triggered_stamp_std_s: NonNegative = 0.0  # hardware trigger: the line's edge, give or take the camera's input
    pose_clock_offset_std_s: NonNegative = 0.0

    def lead_tip_std_m(self, component: str) -> float:
        return self.lead_tip_std_mm.get(component, self.lead_tip_std_mm.get("default", 0.0)) * MM


class Vibration(StrictModel):
    """The tool's residual vibration: one lightly damped structural mode driven by the commanded
    acceleration (base excitation), which the joint encoders, and so the reported pose, do not see.
    `participation` 0 is an arm that stops dead."""

    frequency_hz: Positive = 10.0
    damping_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.05
    participation: NonNegative = 0.0

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.frequency_hz


class Contact(StrictModel):
    """What happens where a lead meets the board. `chamfer_mm` 0 is the sharp geometric test (a tip
    inside the clearance goes in, any other stops the probe)."""

    chamfer_mm: NonNegative = 0.0  # a lead tip's edge break: a tip this far beyond the clearance is guided in by bending the lead
    guide_friction: Annotated[float, Field(ge=0, lt=1)] = 0.3  # lead on the hole's edge, the 45 degree edge break
    lead_modulus_gpa: dict[str, Positive] = Field(default_factory=lambda: {"default": 200.0})
    stiffness_n_per_mm: Positive = 20.0  # fingers, part and fixture in series, when a tip stubs
    damping_ratio: Annotated[float, Field(ge=0)] = 0.0  # of that stack against the moving mass: a force c v at the touch
    moving_mass_kg: Positive = 2.0  # what the stack stops: gripper, part and the wrist's share of the arm
    buckling: bool = False  # a lead pushed beyond its Euler load bends: the part is damaged

    def modulus_n_per_mm2(self, component: str) -> float:
        return self.lead_modulus_gpa.get(component, self.lead_modulus_gpa.get("default", 200.0)) * 1000.0


Factor = Literal["lead_tips", "grasp", "slip", "holes", "board_placement", "vibration", "timestamps", "lighting", "optics"]
FACTORS: dict[str, tuple[str, ...]] = {
    "lead_tips": ("lead_tip_std_mm", "lead_length_std_mm"),
    "grasp": ("in_hand_offset_std_mm", "in_hand_yaw_std_deg", "grasp_tilt_std_deg", "grasp_height_std_mm"),
    "slip": ("slip_per_stub_std_mm",),
    "holes": ("hole_position_std_mm", "hole_diameter_std_mm"),
    "board_placement": ("board_translation_std_mm", "board_yaw_std_deg"),
    "vibration": (),  # Vibration.participation
    "timestamps": ("exposure_stamp_std_s", "triggered_stamp_std_s", "pose_clock_offset_std_s"),
    "lighting": ("lamp_direction_std_deg",),
    "optics": (),  # the lenses and the print, `sim.optics.Optics.scaled`
}


def _scaled(value: object, factor: float) -> object:
    if isinstance(value, dict):
        return {key: item * factor for key, item in value.items()}
    assert isinstance(value, float | int)
    return value * factor


def scaled_tolerances(
    published: tuple[Uncertainty, Vibration], ideal: tuple[Uncertainty, Vibration], scales: dict[str, float]
) -> tuple[Uncertainty, Vibration]:
    """The ideal world with each factor named in `scales` at that multiple of its published figure
    (the robustness sweep's worlds: one factor alone at 0, 1, 2 or 3 times, or all of them)."""
    unknown = set(scales) - set(FACTORS)
    if unknown:
        raise ValueError(f"unknown tolerance factor(s) {sorted(unknown)}; known: {', '.join(FACTORS)}")
    uncertainty_changes: dict[str, object] = {}
    vibration = ideal[1]
    for factor, scale in scales.items():
        if not math.isfinite(scale) or scale < 0:
            raise ValueError(f"tolerance factor {factor}: scale {scale} must be a finite number >= 0")
        for field in FACTORS[factor]:
            uncertainty_changes[field] = _scaled(getattr(published[0], field), scale)
        if factor == "vibration":
            vibration = published[1].model_copy(update={"participation": published[1].participation * scale})
    return ideal[0].model_copy(update=uncertainty_changes), vibration
