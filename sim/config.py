"""Settings of the sim backend (the `backend:` section of a sim cell config)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from core.config_loading import StrictModel
from core.recipe import Recipe, check_board_layout, load_recipe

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


class Shift(StrictModel):
    """A change of the world the controller is not told about, from the `after_grasps`-th grasp on:
    a camera that moved, other lighting, or another supplier's part (colour, body size)."""

    kind: Literal["camera_moved", "lighting", "supplier_change"]
    after_grasps: Annotated[int, Field(ge=0)] = 0
    camera: str | None = None  # camera_moved: which one (default: the first)
    translation_mm: tuple[float, float, float] = (3.0, 0.0, 0.0)
    rotation_deg: float = 0.5  # about a fixed, seeded axis
    ambient_scale: Positive = 0.12  # lighting (default: the cell's lamp failed, room light only)
    key_scale: Positive = 0.1
    tint: tuple[Positive, Positive, Positive] = (1.0, 1.0, 1.0)
    lamp_intensity: Annotated[float, Field(ge=0)] = 0.0  # a new lamp from the side, of this colour (x tint)
    lamp_direction: tuple[float, float, float] = (-0.8, 0.6, -0.5)
    body_color: tuple[float, float, float] | None = (0.85, 0.85, 0.8)  # supplier_change
    body_scale: Positive = 1.0


SHIFT_KINDS = ("camera_moved", "lighting", "supplier_change")


def parse_shift(text: str) -> Shift:
    """`KIND@N` (e.g. `camera_moved@20`): the scenario's defaults from the N-th grasp on."""
    kind, _, after = text.partition("@")
    if kind not in SHIFT_KINDS or not after.isdigit():
        raise ValueError(f"--shift '{text}': expected KIND@N with KIND one of {', '.join(SHIFT_KINDS)} and N a grasp count")
    return Shift(kind=kind, after_grasps=int(after))  # type: ignore[arg-type]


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
    shifts: list[Shift] = Field(default_factory=list, description="changes of the world during a run")

    _board: dict[Path, Recipe] = PrivateAttr(default_factory=dict)

    @field_validator("board_recipes")
    @classmethod
    def _relative_to_cell_file(cls, value: list[Path], info: ValidationInfo) -> list[Path]:
        base = (info.context or {}).get("base_dir")
        if base is None:
            return value
        return [path if path.is_absolute() else Path(base) / path for path in value]

    @model_validator(mode="after")
    def _board_recipes_fit_together(self) -> SimBackendConfig:
        # a bad board recipe is reported as a ConfigError naming that file, not this one
        self._board = {path: load_recipe(path) for path in self.board_recipes}
        check_board_layout(self._board)
        return self

    def loaded_board_recipes(self) -> dict[Path, Recipe]:
        return dict(self._board)
