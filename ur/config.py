"""Settings of the UR backend (the `backend:` section of a real cell's config)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Discriminator, Field, Tag, ValidationInfo, field_validator

from core.config_loading import StrictModel

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Register = Annotated[int, Field(ge=0, le=255)]  # a Robotiq byte register: 0 open, 255 closed
Port = Annotated[int, Field(ge=1, le=65535)]


class RobotSettings(StrictModel):
    """The UR controller: address, connection timeout and the guarded probe."""

    host: str = Field(description="controller IP address or host name")
    connect_timeout_s: Positive = 5.0
    probe_speed_mm_s: Positive = 10.0
    probe_acceleration_mm_s2: Positive = 500.0
    stop_acceleration_mm_s2: Positive = Field(2000.0, description="the guarded probe's braking (stopL) once the force crossed its threshold")
    contact_detect_s: Positive = Field(
        0.008, description="from the force crossing the threshold to the arm braking: RTDE's 2 ms frame, the host's 4 ms poll, "
        "the stop command's 2 ms cycle (sets the contact speed, core/probing.py)")
    max_force_n: Positive = Field(25.0, description="stop and fail above this force, whatever the recipe says")
    command_timeout_s: Positive = Field(30.0, description="longest any single motion may take")
    stale_data_s: Positive = Field(0.5, description="robot state older than this counts as a lost connection")
    max_recoveries: Annotated[int, Field(ge=0)] = Field(
        3, description="automatic recoveries (protective stop, lost connection) per run before it stops and asks for a person"
    )
    reconnect_backoff_s: list[Positive] = Field(
        default_factory=lambda: [0.5, 1.0, 2.0],
        description="after a lost connection: wait this long before each reconnect attempt (counts as one recovery)",
    )
    recovery_timeout_s: Positive = Field(
        20.0, description="how long a recovery may wait for the controller to allow the unlock (UR: 5 s after the stop)"
    )
    driver: Literal["process", "thread"] = Field(
        "process", description="process: ur_rtde in a supervised child (a crash or hang in it is a clean fault)"
    )
    command_ack_timeout_s: Positive = Field(
        1.0, description="longest a command (moveL, stopL, zeroFtSensor) may take to be accepted; normally a few ms"
    )


class GripperSettings(StrictModel):
    """Robotiq 2F gripper through its URCap's socket server (ASCII protocol, port 63352)."""

    host: str | None = Field(None, description="default: the robot's host")
    port: Port = 63352
    timeout_s: Positive = 5.0
    speed: Register = 255
    force: Register = 100
    closed_position: Register = 255
    open_position: Register = 0
    width_map: tuple[tuple[Register, NonNegative], tuple[Register, NonNegative]] | None = Field(
        default=None, description="two [position, width_mm] pairs measured on this gripper (close it on two gauge blocks and read the "
        "position it reports); with them the fingers open only to the width a plan asks (gripper_clearance_mm), without "
        "them to open_position")

    @field_validator("width_map")
    @classmethod
    def _distinct_points(cls, value: tuple[tuple[int, float], tuple[int, float]] | None) -> tuple[tuple[int, float], tuple[int, float]] | None:
        if value is not None and (value[0][0] == value[1][0] or value[0][1] == value[1][1]):
            raise ValueError("the two [position, width_mm] pairs must differ in both position and width")
        return value

    def position_for(self, width_mm: float) -> int:
        """The position register that opens the fingers to `width_mm` (the map's line, within 0-255)."""
        if self.width_map is None:
            return self.open_position
        (p1, w1), (p2, w2) = self.width_map
        return int(min(max(round(p1 + (width_mm - w1) * (p2 - p1) / (w2 - w1)), 0), 255))


class CameraSource(StrictModel):
    """Where one camera's images come from through OpenCV: a device index, a device path, a video
    file or URL, or a glob of image files (replayed in order, for tests and dry runs)."""

    driver: Literal["opencv"] = "opencv"
    source: int | str

    @field_validator("source")
    @classmethod
    def _resolve_files(cls, value: int | str, info: ValidationInfo) -> int | str:
        base = (info.context or {}).get("base_dir")
        if isinstance(value, str) and "://" not in value and not value.startswith("/dev/") and base is not None:
            path = Path(value)
            return str(path if path.is_absolute() else (Path(base) / path))
        return value


class GenICamSource(StrictModel):
    """A machine-vision camera (GigE Vision or USB3 Vision) through Aravis's GenICam access
    (`ur/genicam.py`): its features are set and read back when the cell connects."""

    driver: Literal["genicam"]
    device: str = Field(description="the camera as Aravis names it: its device id (vendor-model-serial), serial number or IP address")
    pixel_format: str = Field("Mono8", description="GenICam PixelFormat (Mono8, RGB8, BayerRG8, ...): one the camera offers")
    exposure_us: Positive = Field(10000.0, description="ExposureTime; read back, and every frame carries it")
    gain_db: Annotated[float, Field(ge=0)] | None = Field(None, description="Gain (none: as the camera is set)")
    trigger: Literal["software"] = Field("software", description=(
        "software: the host sends TriggerSoftware for every frame and bounds the camera's clock by the command's round trip"))
    trigger_latency_s: tuple[float, float] = Field((0.0, 0.001), description=(
        "[earliest, latest]: the frame's stamp at least `earliest` after the trigger command was sent and at most "
        "`latest` after it was acknowledged (a data sheet's trigger latency and jitter; a camera that stamps when its "
        "exposure starts: [0, about 1 ms]): the bounds on where the camera's clock lies on the host's"))

    @field_validator("trigger_latency_s")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not all(map(math.isfinite, value)) or value[0] > value[1]:
            raise ValueError("trigger_latency_s must be two finite seconds, the earliest first")
        return value
    frame_timeout_s: Positive = Field(1.0, description="a frame not in memory this long after its trigger is a fault of the camera")
    buffers: Annotated[int, Field(ge=2, le=64)] = 4
    incomplete_retries: Annotated[int, Field(ge=0, le=10, description=(
        "a frame that arrives incomplete (packets lost on a GigE link, or the first frame after the readout window "
        "changed) is triggered again this many times before it is a fault of the camera"))] = 2

    @property
    def describe(self) -> str:
        return f"GenICam device {self.device!r}"


def _camera_driver(value: object) -> str:
    if isinstance(value, dict):
        return str(value.get("driver", "opencv"))
    return str(getattr(value, "driver", "opencv"))


CameraSettings = Annotated[
    Annotated[CameraSource, Tag("opencv")] | Annotated[GenICamSource, Tag("genicam")], Discriminator(_camera_driver)
]


class TravelLimits(StrictModel):
    """Below the safe plane (board + safe height) the TCP may only go near a nominal hole (within
    the servo's and the spiral's reach plus this margin) or a feeder."""

    margin_mm: NonNegative = 2.0
    feeder_radius_mm: Positive = 5.0


class URBackendConfig(StrictModel):
    type: str = "ur"
    robot: RobotSettings
    tool_rotation_xyz_deg: tuple[float, float, float] = Field(
        (180.0, 0.0, 0.0), description="the robot's TCP frame relative to the part frame (fixed-axis x, y, z)"
    )
    gripper: GripperSettings = GripperSettings(host=None)
    cameras: dict[str, CameraSettings]
    travel_limits: TravelLimits = TravelLimits()
