"""Cell configuration: what the controller knows about the cell (nominal calibration, limits)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from core.config_loading import StrictModel, load_model
from core.geometry import MM, Pose, quaternion_wxyz_to_matrix, rotation_z

Positive = Annotated[float, Field(gt=0)]
NonNegativeMm = Annotated[float, Field(ge=0)]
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
    transit: Literal["linear", "joint"] = Field(default="linear", description=(
        "the long moves between feeder, board and reject bin: straight lines at speed_mm_s, or joint-space moves "
        "(moveJ) at the joint limits below, every joint starting and stopping together"))
    joint_speed_rad_s: Annotated[float, Field(gt=0, le=math.pi, description="the leading joint's speed in a joint-space move (UR5e: 180 deg/s every joint)")] = math.pi
    joint_acceleration_rad_s2: tuple[Positive, Positive, Positive, Positive, Positive, Positive] = Field(
        default=(13.0, 6.0, 19.5, 19.5, 19.5, 19.5), description=(
            "each joint's acceleration in a joint-space move, base to wrist 3 (rad/s^2); UR publishes torque, not "
            "acceleration, limits"))
    tcp_speed_mm_s: Positive = Field(default=1000.0, description="the TCP's speed at most, in a joint-space move too (UR5e: typical TCP speed 1 m/s)")
    tool_length_mm: Positive = Field(default=170.0, description="from the flange to the TCP, along the flange's axis (for the arm's kinematics)")
    blend_radius_mm: NonNegativeMm = Field(default=0.0, description=(
        "the next move starts this far before a lift, a transit or a retract ends, and the arm blends the two "
        "without stopping (it keeps within this radius of the corner's path: the pin tips stay at least "
        "safe_height_mm less this above the board); 0: every move stops"))
    linear_acceleration: Literal["fixed", "joint_limits"] = Field(default="fixed", description=(
        "lines other than fine ones: at acceleration_mm_s2 (fixed), or each at the largest acceleration that keeps "
        "every joint inside joint_acceleration_rad_s2 through the arm's kinematics (joint_limits)"))
    fine_zone_mm: NonNegativeMm = Field(default=0.0, description=(
        "a fine move longer than this goes at the transit speed until this far from its target, then at the fine speed"))
    pose_clock_uncertainty_s: Annotated[float, Field(ge=0, description=(
        "how well the host knows the instant a reported pose belongs to (the controller's clock on the host's): a "
        "frame exposed while the arm moves at v is labelled up to v times this off, so collection in motion sweeps "
        "no faster than its collection.max_pose_error_mm over it"))] = 0.0


class BoardPlacement(StrictModel):
    """Nominal pose of the PCB's top surface centre in the cell frame, and the board's outline."""

    position_mm: Vec3
    yaw_deg: float = 0.0
    size_mm: tuple[Positive, Positive, Positive] = Field(description="length (board x), width (board y), thickness")

    def cell_from_board(self) -> Pose:
        return Pose(np.asarray(self.position_mm) * MM, rotation_z(np.deg2rad(self.yaw_deg)))


class CellVolume(StrictModel):
    """Where the TCP may ever be, in the cell frame: a box the cell's guarding and fixtures leave
    free, and the sphere the robot reaches around its base. Every target is checked against both."""

    min_mm: Vec3
    max_mm: Vec3
    robot_base_mm: Vec3 = Field(description="the robot's base origin (for a UR cell: the cell frame's origin)")
    reach_mm: Positive = Field(description="the robot's reach from its base (UR5e 850, UR10e 1300, UR3e 500)")
    max_insertion_tilt_deg: Annotated[float, Field(ge=0, le=60)] = Field(
        10.0, description="largest angle between an insertion direction and the board's inward normal"
    )

    @model_validator(mode="after")
    def _ordered(self) -> CellVolume:
        for axis, low, high in zip("xyz", self.min_mm, self.max_mm, strict=True):
            if low >= high:
                raise ValueError(f"min_mm {axis} ({low}) must be below max_mm {axis} ({high})")
        return self

    def outside(self, point_mm: Vec3 | np.ndarray) -> str | None:
        """Why a cell-frame point (mm) is not allowed, or None."""
        point = np.asarray(point_mm, dtype=float)
        for axis, value, low, high in zip("xyz", point, self.min_mm, self.max_mm, strict=True):
            if not low <= value <= high:
                return f"{axis} = {value:.1f} mm is outside the cell's workspace box [{low}, {high}] mm"
        distance = float(np.linalg.norm(point - np.asarray(self.robot_base_mm)))
        if distance > self.reach_mm:
            return f"{distance:.0f} mm from the robot's base, beyond its reach of {self.reach_mm:.0f} mm"
        return None


class RayExecutor(StrictModel):
    """Where the cell's heavy jobs run when they run on a Ray cluster."""

    address: str = Field(description="the cluster: 'host:6379' on one of its nodes, 'ray://host:10001' from outside it")
    gpus: Literal["auto"] | Annotated[int, Field(ge=0)] = Field(
        default="auto", description="GPUs per training: auto is one when the cluster has any, else none"
    )
    connect_timeout_s: Positive = 30.0
    retry_after_s: Positive = Field(default=300.0, description="after the cluster was unreachable, the next training waits this long")


class TrainingExecution(StrictModel):
    """Where the cell's trainings run (a recipe's `training:` is what they learn)."""

    executor: Literal["local", "ray"] = Field(default="local", description="local: a process on the controller; ray: a task on `ray.address`")
    ray: RayExecutor | None = None

    @model_validator(mode="after")
    def _ray_has_address(self) -> TrainingExecution:
        if self.executor == "ray" and self.ray is None:
            raise ValueError("executor is 'ray' but trainer.ray (with its address) is missing")
        return self


class Tracking(StrictModel):
    """MLflow: every training logged as a run, every model switched on registered as a version."""

    uri: str = Field(description="an MLflow tracking URI: http://server:5000, sqlite:///path.db, ...")
    registry_uri: str | None = Field(default=None, description="the model registry, if not the tracking URI")
    experiment: str = "servocell"
    artifact_location: str | None = Field(
        default=None, description="where a new experiment keeps its runs' models (default: the tracking server's; "
        "for a sqlite: URI, MLflow's ./mlruns)"
    )
    alias: str = Field(default="servo", pattern=r"^[A-Za-z0-9_-]+$", description="the alias of the version a cell servoes with")


class RecordsPolicy(StrictModel):
    """What the cell keeps of its runs (core/retention.py): summaries and event logs always, datasets
    and models always; tree snapshots, crops and frames of the newest runs whole, of older ones those
    of failed cycles and a sample."""

    keep_full_runs: Annotated[int, Field(ge=1, description="per component or board job, the newest runs kept whole")] = 5
    sample_every_cycles: Annotated[int, Field(ge=1, description="of an older run's cycles that went well (a job's: boards), every n-th keeps its snapshots and crops")] = 10
    budget_mb: Annotated[float | None, Field(gt=0, description=(
        "the runs of one component or board job; over it, the oldest runs lose their snapshots, crops and frames (summaries "
        "and event logs stay), and a run still over it writes no further snapshots or crops; none: no budget"))] = 2000.0
    min_free_mb: Annotated[float, Field(ge=0, description="a run does not start, and stops after the cycle in progress, with less free disk than this")] = 500.0
    rotate_every_cycles: Annotated[int | None, Field(ge=1, description=(
        "a run still going archives its snapshots, crops and frames every so many cycles (a job's: boards) as an older run's "
        "are archived, so a run of days stays bounded; none: only once newer runs follow it"))] = 50


class ProbePolicy(StrictModel):
    """How an insertion attempt descends so that a stubbed lead's peak force stays within a margin of
    the recipe's threshold, however stiff the fixture (`core/probing.py`)."""

    slow_near_contact: bool = Field(default=True, description=(
        "false: every descent at the approach speed all the way, as the cell probed before (only for a stack known to be soft)"))
    max_stiffness_n_per_mm: Annotated[float, Field(gt=0, description=(
        "the stiffest contact expected (leads, part, fingers and board in series) until a probe has measured it"))] = 1000.0
    peak_margin_n: Annotated[float, Field(gt=0, description="a stub's peak force stays within this of the recipe's force threshold")] = 10.0
    touch_window_mm: Annotated[float, Field(ge=0, description=(
        "either side of the nominal contact, where a part's tips may touch before probes have shown the scatter "
        "(its leads' length and the grasp's height, 3 sigma)"))] = 0.35
    touch_gap_mm: Annotated[float, Field(ge=0, description=(
        "either side of where the same part touched before, at least: a UR5e's +-0.03 mm repeatability (ISO 9283) is 0.0083 mm "
        "per axis, 5 sigma of two moves' difference 0.06 mm; wider where the stubs show more"))] = 0.06
    hop_mm: Annotated[float | None, Field(gt=0, description=(
        "once the part in the gripper has stubbed, its next attempts start with its tips this far above where they may "
        "touch (the band either side of its stubs) instead of at the recipe's hover height: a search's attempts move "
        "between points and back up over this and the band only. 0.1 mm clears what a board's surface varies over a "
        "search disc: bow and twist within IPC-6012's 0.75 % (0.02 mm over 3 mm) and a pad's copper and finish "
        "(35 um + up to 40 um of HASL) (none: every attempt from the hover height)"))] = 0.1


class LearningPolicy(StrictModel):
    """What a component the cell has no model for starts from."""

    prior: bool = Field(default=True, description=(
        "a component with no model of its own servoes provisionally with the workspace's prior (`cell prior`: one network "
        "on every component configured there) when the prior's estimate for a component it never saw is inside the "
        "recipe's provisional limit, and its own models start from the prior's weights; false: every component starts blind"))


class CellConfig(StrictModel):
    """A cell as the controller knows it. The file may build on others (`extends`: a path or a list,
    merged in order under its own keys), as the simulated cells build on a hardware profile."""

    name: str
    profile: str | None = Field(None, description="the hardware profile this cell describes (named in every run's summary)")
    tolerances: str | None = Field(
        None, description="the tolerance set of the world this cell runs in (configs/cells/tolerances/; named in every run's summary)"
    )
    cameras: Annotated[list[CameraConfig], Field(min_length=2)]
    board: BoardPlacement
    motion: MotionLimits = MotionLimits()
    workspace: CellVolume
    safe_height_mm: Positive = Field(30.0, description="transit height of the pin tips above the board")
    gripper_clearance_mm: NonNegativeMm | None = Field(default=None, description=(
        "the fingers open only this far beyond the part's body (across the faces they hold) to release it and before "
        "grasping it, the second while the arm moves to the feeder; none: fully open every time"))
    reject_position_mm: Vec3
    camera_capture: Literal["together", "one_after_another"] = Field(
        default="together", description="together: every camera's capture started at once, as its trigger allows; "
        "one_after_another: each camera triggered when the last frame is in memory (the paper's Algorithm 1)"
    )
    training_slots: int | Literal["auto"] = Field(
        "auto", description="trainings at once on the controller: auto is one on a small CPU machine, more with cores or a GPU"
    )
    trainer: TrainingExecution = TrainingExecution()
    tracking: Tracking | None = Field(default=None, description="MLflow tracking and registry; none: nothing is tracked")
    records: RecordsPolicy = RecordsPolicy()
    probe: ProbePolicy = ProbePolicy()
    learning: LearningPolicy = LearningPolicy()
    backend: dict[str, Any] = Field(description="type: the backend's registered name, plus its own settings")

    @model_validator(mode="before")
    @classmethod
    def _trainer_was_training(cls, data: Any) -> Any:
        if isinstance(data, dict) and "training" in data:
            raise ValueError("training: a cell's executor is now `trainer:` (a recipe's `training:` is what a training "
                             "learns); rename the key")
        return data

    @model_validator(mode="after")
    def _unique_cameras(self) -> CellConfig:
        names = [camera.name for camera in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: names must be unique, got {names}")
        if "type" not in self.backend:
            raise ValueError("backend.type is missing (e.g. 'sim')")
        if self.motion.blend_radius_mm > self.safe_height_mm / 2:
            raise ValueError(f"motion.blend_radius_mm ({self.motion.blend_radius_mm:g}) must be at most half of safe_height_mm "
                             f"({self.safe_height_mm:g}): a blended corner keeps the pin tips that much lower over the board")
        return self

    @property
    def backend_type(self) -> str:
        return str(self.backend["type"])


def load_cell_config(path: Path) -> CellConfig:
    return load_model(path, CellConfig, extends=True)
