"""Settings of the sim backend (the `backend:` section of a sim cell config)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from cell.config_loading import StrictModel

NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]
Range = tuple[NonNegative, NonNegative]


class TimeModel(StrictModel):
    """How the simulated clock advances (the motion itself uses the cell's motion limits)."""

    settle_s: NonNegative = 0.005
    probe_speed_mm_s: Positive = 30.0
    probe_acceleration_mm_s2: Positive = 1500.0
    contact_detect_s: NonNegative = 0.02
    gripper_s: NonNegative = 0.3
    exposure_s: NonNegative = 0.02
    charge_compute_time: bool = True


class Uncertainty(StrictModel):
    """Hidden errors the controller does not know (standard deviations unless named otherwise)."""

    board_translation_std_mm: NonNegative = 0.15
    board_yaw_std_deg: NonNegative = 0.05
    hole_position_std_mm: NonNegative = 0.005
    in_hand_offset_std_mm: NonNegative = 0.15
    in_hand_yaw_std_deg: NonNegative = 0.15
    camera_position_std_mm: NonNegative = 1.0
    camera_rotation_std_deg: NonNegative = 0.2
    grasp_failure_probability: Annotated[float, Field(ge=0, le=1)] = 0.02


class Lighting(StrictModel):
    ambient_range: Range = (0.25, 0.45)
    key_light_range: Range = (0.8, 1.6)
    color_jitter: Annotated[float, Field(ge=0, le=0.5)] = 0.05

    @model_validator(mode="after")
    def _ordered(self) -> Lighting:
        for name in ("ambient_range", "key_light_range"):
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(f"{name}: lower bound {low} exceeds upper bound {high}")
        return self


class BoardGeometry(StrictModel):
    size_mm: tuple[Positive, Positive, Positive] = (80.0, 60.0, 1.6)
    color: tuple[float, float, float] = (0.05, 0.32, 0.12)


class SimBackendConfig(StrictModel):
    type: Literal["sim"]
    cell_seed: Annotated[int, Field(ge=0)] = 0  # this simulated cell's own, constant calibration errors
    shader: Literal["minimal", "default"] = "minimal"
    board: BoardGeometry = BoardGeometry()
    board_recipes: list[Path] = Field(
        default_factory=list, description="recipes whose footprints the simulated PCB carries"
    )
    time_model: TimeModel = TimeModel()
    uncertainty: Uncertainty = Uncertainty()
    lighting: Lighting = Lighting()

    @field_validator("board_recipes")
    @classmethod
    def _relative_to_cell_file(cls, value: list[Path], info: ValidationInfo) -> list[Path]:
        base = (info.context or {}).get("base_dir")
        if base is None:
            return value
        return [path if path.is_absolute() else Path(base) / path for path in value]
