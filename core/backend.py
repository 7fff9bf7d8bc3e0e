"""What a behaviour-tree leaf may ask of the cell, independent of the robot or simulator."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from core.cell_config import CellConfig
from core.charuco import CharucoBoardSpec
from core.geometry import Pose, Vector
from core.recipe import Recipe


@dataclass(frozen=True)
class PixelWindow:
    """A rectangular region of a camera's full sensor (sensor ROI readout)."""

    x0: int
    y0: int
    width: int
    height: int


@dataclass(frozen=True)
class Frame:
    camera: str
    image: NDArray[np.uint8]  # (height, width, 3) RGB
    window: PixelWindow
    timestamp_s: float  # the start of the exposure, on the cell's clock
    received_s: float | None = None  # when the frame was in memory (None: not known)
    exposure_s: float = 0.0  # how long the sensor integrated (0: not known, taken as an instant)

    @property
    def mid_exposure_s(self) -> float:
        """The instant a frame of a moving scene shows on average (the middle of its exposure)."""
        return self.timestamp_s + 0.5 * self.exposure_s


@dataclass(frozen=True)
class ContactResponse:
    """What a backend's guarded descent does once the force crosses its threshold."""

    approach_m_s: float  # the descent's speed away from the contact band
    detect_s: float  # from the crossing to the arm beginning to brake
    brake_m_s2: float


@dataclass(frozen=True)
class Descent:
    """A guarded descent as legs along the axis from the attempt's start: each `(until_m, speed_m_s)`
    one guarded linear move, rest to rest; the last ends at the full depth."""

    legs: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class InsertionAttempt:
    inserted: bool
    contact_force_n: float  # the peak: a stub's, or what guiding the leads in took
    depth_reached_m: float
    touch_m: float | None = None  # along the axis from the start, where the force showed the tips touching
    stiffness_n_per_m: float | None = None  # the force's rise over the travel after the threshold (a stub's)


@runtime_checkable
class CellBackend(Protocol):
    """One cell: arm, gripper, cameras and a clock. Calls may block; leaves run them off-tick."""

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def now(self) -> float:
        """Seconds on the cell's clock (simulated for the sim, monotonic wall time otherwise)."""
        ...

    def account_compute(self, seconds: float) -> None:
        """Charge controller compute time to the clock; a real cell's clock runs by itself."""
        ...

    def tcp_pose(self) -> Pose: ...

    def move_linear(self, target: Pose, fine: bool = False, blend_m: float = 0.0) -> None:
        """Linear TCP move at the configured transit (or fine) speed and acceleration. With `blend_m`,
        it may return once the arm is that near the target, still moving: a next move blends in there,
        any other command lets this one end first (a backend that cannot blend stops)."""
        ...

    def attempt_insertion(
        self, start: Pose, direction: Vector, travel_m: float, depth_m: float, force_threshold_n: float,
        descent: Descent | None = None,
    ) -> InsertionAttempt:
        """One guarded attempt: go to `start`, descend along `direction` by up to
        `travel_m + depth_m` until the contact force exceeds the threshold, at the contact speed
        through `descent`'s band. Inserted when the full depth is reached; otherwise the TCP is back
        at `start`."""
        ...

    def contact_response(self) -> ContactResponse:
        """The guarded descent's speed, detection time and braking (`core.probing`)."""
        ...

    def zero_force_sensor(self) -> None: ...

    def gripper_close(self) -> bool:
        """Close the gripper; True when it holds a part."""
        ...

    def gripper_open(self, width_m: float | None = None) -> None:
        """Open fully, or to `width_m` between the fingers. With nothing held the fingers may still be
        moving when this returns (a pre-grasp opening runs while the arm moves on; a close waits for it)."""
        ...

    def capture(self, windows: dict[str, PixelWindow], settle_to_mm: float | None = None) -> dict[str, Frame]:
        """Expose every named camera and read out the given sensor windows: all at once, or one after
        the other where the cell config's `camera_capture` says so. After a move, an exposure waits for
        the tool's residual vibration to decay: below `settle_to_mm` where the caller needs less than
        the cell's default precision (a coarse first look), below the cell's own figure otherwise."""
        ...

    def stop(self) -> None:
        """Stop any motion now (called from another thread when a leaf is preempted)."""
        ...


@runtime_checkable
class KnowsCameraClocks(Protocol):
    """A cell whose cameras stamp frames on clocks of their own, mapped onto the cell's."""

    def camera_clock_uncertainty_s(self) -> dict[str, float | None]:
        """Per camera: how well its clock is known on the cell's (half the width of its bounds; None:
        not a camera with a clock of its own, or no frame yet)."""
        ...


@runtime_checkable
class MovesWhileCapturing(Protocol):
    """A cell that can capture while the arm moves (continuous servoing): moves are commanded
    without waiting (a new one takes over from the arm's current motion), and the arm's reported
    pose is known at any recent instant on the cell's clock, the clock its frames are stamped on."""

    def start_move_linear(self, target: Pose, fine: bool = False, speed_m_s: float | None = None) -> None:
        """Command a linear move and return at once; one commanded during another replaces it.
        `speed_m_s`: slower than the cell's speed for the move (a sweep that exposes frames on the way)."""
        ...

    def tcp_pose_at(self, timestamp_s: float) -> Pose:
        """The reported TCP pose at a past instant of the cell's clock (within the last second or so)."""
        ...

    def wait_for_motion(self, within_m: float = 0.0) -> None:
        """Return when the arm is within `within_m` of the last commanded target, still moving or
        not (0: when the move has ended and the arm is at rest)."""
        ...


@runtime_checkable
class MovesInJointSpace(Protocol):
    """A cell whose arm can move joint by joint (a UR's moveJ): faster over long transits than a line,
    along a curved path that the backend checks against the workspace before it moves."""

    def move_joint(self, target: Pose, blend_m: float = 0.0) -> None:
        """As `move_linear`, the joints along one profile instead of the TCP along a line."""
        ...


@runtime_checkable
class ReplayableWorld(Protocol):
    """A simulator whose world draws (board, lighting, misfeeds, grasps) can be restarted from a
    seed, so that two runs meet the same world in the same cycle whatever happened before."""

    def restart_world(self, rng: np.random.Generator) -> None:
        """Draw all later world randomness from `rng`, starting with a new board now."""
        ...


@runtime_checkable
class ChangesBoards(Protocol):
    """A cell that puts the next board in the fixture itself (the sim; a conveyor on a real line)."""

    def load_board(self, already_on_board: Sequence[str] = ()) -> None: ...


@runtime_checkable
class ClearsStop(Protocol):
    """A backend whose stop request holds until cleared: every move after `stop()` is refused until
    the next job starts (the worker clears it then), so a stop between two moves of a job is kept."""

    def clear_stop(self) -> None: ...


@runtime_checkable
class DescribesBoard(Protocol):
    """Backend settings that name the other components on the board (their holes bound the search)."""

    def loaded_board_recipes(self) -> dict[Path, Recipe]: ...


@runtime_checkable
class RecoversFaults(Protocol):
    """A backend that can recover from some latched faults by itself (a real arm's protective stop)."""

    def recover(self) -> str:
        """Clear the latched fault and bring the cell to a state a new cycle may start from; returns
        what was done. Raises BackendError (with the first cause) when it may not or cannot."""
        ...


@runtime_checkable
class FaultReporting(Protocol):
    """A backend that can tell a failed cycle from a cell that cannot go on."""

    def fault(self) -> str | None:
        """Why the cell cannot go on (lost connection, protective stop, ...), or None."""
        ...


@dataclass(frozen=True)
class BackendRequest:
    """What a backend's factory is given: the cell, its own validated `backend` section, the job's
    recipes (by file, the one the job is about last) and a seeded generator."""

    cell: CellConfig
    cell_path: Path
    settings: Any  # the backend's own config model, validated from the cell config's `backend` section
    recipes: Mapping[Path, Recipe]
    rng: np.random.Generator
    world_changes: tuple[str, ...] = ()  # scripted changes of a simulated world (`cell run --shift`)
    whole_board: bool = False  # the recipes are every component on the board (a board job)


class BackendFactory(Protocol):
    def __call__(self, request: BackendRequest) -> CellBackend: ...


@runtime_checkable
class HoldsCalibrationBoard(Protocol):
    """A cell whose arm holds a calibration board for `cell calibrate`: a real cell is told that the
    operator mounted it (and where, relative to the TCP); the simulator also renders it there."""

    def hold_calibration_board(self, spec: CharucoBoardSpec, tcp_from_board: Pose) -> None: ...

    def release_calibration_board(self) -> None: ...
