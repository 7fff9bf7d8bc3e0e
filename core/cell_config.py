"""Cell configuration: what the controller knows about the cell (nominal calibration, limits)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from core.config_loading import StrictModel, load_model
from core.geometry import MM, Pose, quaternion_wxyz_to_matrix, rotation_z

Positive = Annotated[float, Field(gt=0)]
Vec3 = tuple[float, float, float]


class Intrinsics(StrictModel):
    """Pinhole intrinsics in OpenCV convention, for the full sensor."""

    width: Annotated[int, Field(gt=0)]
    height: Annotated[int, Field(gt=0)]
    fx: Positive
    fy: Positive
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


class Extrinsics(StrictModel):
    """Camera pose in the cell frame (camera axes as OpenCV: x right, y down, z forward)."""

    position_mm: Vec3
    quaternion_wxyz: tuple[float, float, float, float]

    @model_validator(mode="after")
    def _non_zero(self) -> Extrinsics:
        if float(np.linalg.norm(self.quaternion_wxyz)) < 1e-9:
            raise ValueError("quaternion_wxyz must not be all zeros")
        return self

    def cell_from_camera(self) -> Pose:
        return Pose(np.asarray(self.position_mm) * MM, quaternion_wxyz_to_matrix(self.quaternion_wxyz))


class CameraConfig(StrictModel):
    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]
    intrinsics: Intrinsics
    extrinsics: Extrinsics
    window_px: Annotated[int, Field(ge=32, le=2048)] = 256


class MotionLimits(StrictModel):
    speed_mm_s: Positive = 250.0
    acceleration_mm_s2: Positive = 1200.0
    fine_speed_mm_s: Positive = 50.0
    fine_acceleration_mm_s2: Positive = 800.0


class BoardPlacement(StrictModel):
    """Nominal pose of the PCB's top surface centre in the cell frame."""

    position_mm: Vec3
    yaw_deg: float = 0.0

    def cell_from_board(self) -> Pose:
        return Pose(np.asarray(self.position_mm) * MM, rotation_z(np.deg2rad(self.yaw_deg)))


class CellConfig(StrictModel):
    """A cell as the controller knows it. The file may build on others (`extends`: a path or a list,
    merged in order under its own keys), as the simulated cells build on a hardware profile."""

    name: str
    profile: str | None = Field(None, description="the hardware profile this cell describes (named in every run's summary)")
    cameras: Annotated[list[CameraConfig], Field(min_length=2)]
    board: BoardPlacement
    motion: MotionLimits = MotionLimits()
    safe_height_mm: Positive = Field(30.0, description="transit height of the pin tips above the board")
    reject_position_mm: Vec3
    backend: dict[str, Any] = Field(description="type: the backend's registered name, plus its own settings")

    @model_validator(mode="after")
    def _unique_cameras(self) -> CellConfig:
        names = [camera.name for camera in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: names must be unique, got {names}")
        if "type" not in self.backend:
            raise ValueError("backend.type is missing (e.g. 'sim')")
        return self

    @property
    def backend_type(self) -> str:
        return str(self.backend["type"])


def load_cell_config(path: Path) -> CellConfig:
    return load_model(path, CellConfig, extends=True)
