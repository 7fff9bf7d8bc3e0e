"""The UR backend: the cell protocol over a UR arm (ur_rtde), a Robotiq gripper and OpenCV or GenICam cameras."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from core.backend import BackendRequest, ContactResponse, Descent, Frame, InsertionAttempt, PixelWindow
from core.cell_config import CellConfig
from core.charuco import CharucoBoardSpec
from core.errors import BackendError, ConfigError, FaultLatched
from core.geometry import MM, Pose, Vector, project_inplane, rotation_from_axis_angle, rotation_z
from core.plan import plan_for
from core.probing import legs_of
from core.recipe import Recipe
from core.ur_kinematics import (
    ArmModel,
    Unreachable,
    joint_move_rates,
    leading_joint_limits,
    line_rate_needs_start,
    line_rates,
)
from ur.arm import ContactReading, URArm, Waypoint, descent_target
from ur.cameras import camera_for, capture_all
from ur.config import URBackendConfig
from ur.driver import ArmProcess
from ur.robotiq import OBJECT_CLOSING_CONTACT, RobotiqGripper

logger = logging.getLogger(__name__)
PATH_JOINT_SPEED_MAX = 3.0  # ur_rtde checks a path's moveJ to a pose against its tool-speed range, [0, 3]


@dataclass(frozen=True)
class AllowedZone:
    """A vertical cylinder (around the insertion axis) the TCP may enter below the safe plane."""

    name: str
    centre: Vector
    axis: Vector
    radius_m: float

    def distance(self, point: Vector) -> float:
        """From the zone's axis, in-plane."""
        return float(np.linalg.norm(project_inplane(point - self.centre, self.axis)))

    def contains(self, point: Vector) -> bool:
        return self.distance(point) <= self.radius_m


def allowed_zones(cell: CellConfig, settings: URBackendConfig, recipes: Sequence[Recipe]) -> list[AllowedZone]:
    zones = []
    margin = settings.travel_limits.margin_mm
    for recipe in recipes:
        plan = plan_for(recipe, cell)
        reach = recipe.servo.max_correction_mm + recipe.spiral.search_radius_mm + margin
        zones.append(AllowedZone(f"{recipe.name} hole", plan.hole, plan.direction, reach * MM))
        zones.append(AllowedZone(f"{recipe.name} feeder", plan.feeder_pick.position, np.array([0.0, 0.0, -1.0]),
                                 settings.travel_limits.feeder_radius_mm * MM))
    return zones


class URBackend:
    """Real cell. No I/O before connect(); every exit path disconnects."""

    def __init__(self, cell: CellConfig, settings: URBackendConfig, recipes: Sequence[Recipe]) -> None:
        self._cell = cell
        self._settings = settings
        self._arm: URArm | ArmProcess = ArmProcess(settings.robot) if settings.robot.driver == "process" else URArm(settings.robot)
        gripper = settings.gripper
        self._gripper = RobotiqGripper(gripper.host or settings.robot.host, gripper.port, gripper.timeout_s)
        calibration = {camera.name: camera for camera in cell.cameras}
        self._cameras = {name: camera_for(calibration[name], source) for name, source in settings.cameras.items()}
        self._zones = allowed_zones(cell, settings, recipes)
        self._gripper_fault: str | None = None
        self._grab_pool: ThreadPoolExecutor | None = None  # one thread per camera, from connect to disconnect
        self._recoveries = 0
        self._safe_plane_z = (cell.board.position_mm[2] + cell.safe_height_mm) * MM - 1e-6
        rx, ry, rz = np.deg2rad(settings.tool_rotation_xyz_deg)
        self._part_from_tool = rotation_z(rz) @ rotation_from_axis_angle(np.array([0.0, 1.0, 0.0]), ry) @ \
            rotation_from_axis_angle(np.array([1.0, 0.0, 0.0]), rx)
        self._t0 = time.monotonic()
        self._kinematics = ArmModel(tuple(float(v) * MM for v in cell.workspace.robot_base_mm), cell.motion.tool_length_mm * MM)  # type: ignore[arg-type]
        self._pending: list[tuple[Waypoint, Pose]] = []  # blended moves not sent yet (robot frame, cell frame)
        self._holding = True  # the gripper may hold a part until it has opened once

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        try:
            self._arm.connect()
            self._gripper.connect()
            self._gripper.activate()
            for camera in self._cameras.values():
                camera.open()
            if self._grab_pool is None:
                self._grab_pool = ThreadPoolExecutor(max_workers=max(len(self._cameras), 1), thread_name_prefix="camera")
            self._gripper_fault = None
        except BaseException:
            self.disconnect()
            raise
        self._t0 = time.monotonic()

    def disconnect(self) -> None:
        self._pending.clear()
        if self._grab_pool is not None:
            self._grab_pool.shutdown(wait=False, cancel_futures=True)  # a grab that hangs must not hold up the disconnect
            self._grab_pool = None
        for close in (*(camera.close for camera in self._cameras.values()), self._gripper.disconnect, self._arm.disconnect):
            try:
                close()
            except (BackendError, OSError, RuntimeError) as exc:
                logger.warning("disconnect: %s", exc)

    def fault(self) -> str | None:
        """The first cause that stopped the cell (latched until a deliberate recovery)."""
        return self._arm.fault or self._gripper_fault

    def stop(self) -> None:
        self._pending.clear()  # never sent: nothing to stop
        self._arm.request_stop()

    def clear_stop(self) -> None:
        self._arm.clear_stop()

    def recover(self) -> str:
        """After a protective stop or a lost connection (the faults recovered automatically, at most
        robot.max_recoveries times per run; never an emergency stop, a stall, a crash of the driver
        or a force fault): unlock, or reconnect with backoff; then back off along the insertion axis
        to the safe plane, re-zero the force sensor and take the part, if one is held, to the reject
        bin. The next cycle starts afresh."""
        fault, robot = self.fault(), self._settings.robot
        if fault is None:
            return "nothing to recover"
        kind = self._arm.fault_kind if self._arm.fault is not None else "gripper"
        if kind not in ("protective", "connection", "gripper"):
            raise BackendError(f"{fault} (not recovered automatically)")
        if self._recoveries >= robot.max_recoveries:
            raise BackendError(f"{fault}; {self._recoveries} automatic recoveries already made in this run (robot.max_recoveries)")
        self._recoveries += 1
        self._pending.clear()
        done = [self._arm.recover_from_protective_stop() if kind == "protective" else self._reconnect(fault)]
        here = self.tcp_pose()
        if here.position[2] < self._safe_plane_z:
            axis = min(self._zones, key=lambda zone: zone.distance(here.position)).axis
            rise = (self._safe_plane_z + 1e-3 - here.position[2]) / max(abs(float(axis[2])), 1e-6)
            self.move_linear(here.with_position(here.position - np.asarray(axis) * rise), fine=True)
            done.append(f"backed off {rise / MM:.1f} mm along the insertion axis")
        self.zero_force_sensor()
        done.append("force sensor re-zeroed")
        reject = Pose(np.asarray(self._cell.reject_position_mm) * MM, self.tcp_pose().rotation)
        self.move_linear(reject)
        self.gripper_open()
        done.append("part, if any, left in the reject bin")
        return "; ".join(done)

    def _reconnect(self, fault: str) -> str:
        last: BackendError | None = None
        for attempt, delay in enumerate(self._settings.robot.reconnect_backoff_s, start=1):
            time.sleep(delay)
            for close in (self._gripper.disconnect, self._arm.disconnect):
                close()
            try:
                self._arm.connect()
                self._gripper.connect()
                self._gripper.activate()
            except BackendError as exc:
                last = exc
                logger.warning("reconnect attempt %d: %s", attempt, exc)
                continue
            self._gripper_fault = None
            return f"reconnected at attempt {attempt}"
        tries = len(self._settings.robot.reconnect_backoff_s)
        raise BackendError(f"{fault}; {tries} reconnect attempts with backoff failed (last: {last})")

    def _gripper_action(self, position: int, wait: bool = True) -> int:
        """A gripper move, refused while a fault is latched; a gripper failure latches one."""
        fault = self.fault()
        if fault is not None:
            raise FaultLatched(f"gripper command refused: {fault} (latched)", fault)
        gripper = self._settings.gripper
        try:
            return self._gripper.move(position, gripper.speed, gripper.force, wait)
        except BackendError as exc:
            self._gripper_fault = self._gripper_fault or str(exc)
            raise

    # -- clock -----------------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic() - self._t0

    def account_compute(self, seconds: float) -> None:
        """The real clock runs by itself."""

    # -- motion ----------------------------------------------------------------------------
    def _to_robot(self, pose: Pose) -> Pose:
        return Pose(pose.position, pose.rotation @ self._part_from_tool)

    def _from_robot(self, pose: Pose) -> Pose:
        return Pose(pose.position, pose.rotation @ self._part_from_tool.T)

    def tcp_pose(self) -> Pose:
        self._send_pending()
        return self._from_robot(self._arm.tcp_pose())

    def _planned_pose(self) -> Pose:
        """Where the arm will stand once what is buffered has run."""
        return self._pending[-1][1] if self._pending else self.tcp_pose()

    def _check_travel(self, target: Pose) -> None:
        """Before anything is sent: inside the cell's workspace box and the robot's reach, and below
        the safe plane only near a hole or a feeder."""
        outside = self._cell.workspace.outside(target.position / MM)
        if outside is not None:
            where = np.round(target.position / MM, 3).tolist()
            raise BackendError(f"refused a move to {where} mm: {outside} (workspace in the cell config)")
        if target.position[2] >= self._safe_plane_z:
            return
        if any(zone.contains(target.position) for zone in self._zones):
            return
        where = np.round(target.position / MM, 3).tolist()
        raise BackendError(
            f"refused a move to {where} mm: below the safe plane and outside every hole's and feeder's travel zone "
            "(backend.travel_limits)"
        )

    def hold_calibration_board(self, spec: CharucoBoardSpec, tcp_from_board: Pose) -> None:
        """The operator has mounted `spec`'s board on the tool as `tcp_from_board` says; nothing to send."""
        logger.info("calibration board %s x %s squares of %.2f mm held at the TCP", spec.squares[0], spec.squares[1], spec.square_mm)

    def release_calibration_board(self) -> None:
        logger.info("calibration finished: take the board off the tool")

    def move_linear(self, target: Pose, fine: bool = False, blend_m: float = 0.0) -> None:
        """A line; with `blend_m`, held back until the next move, and both sent as one blended path."""
        with self._refusal_ends_the_path():
            self._check_travel(target)
            # where the line starts is read from the arm only where its rates depend on it (not on a probe's fine moves)
            start = self._planned_pose() if line_rate_needs_start(self._cell.motion, fine) else None
            rates = line_rates(self._kinematics, self._cell.motion, start, target, fine)
            self._queue(Waypoint(self._to_robot(target), False, *rates, blend_m), target)

    @contextmanager
    def _refusal_ends_the_path(self) -> Iterator[None]:
        """A move refused after moves that wait to blend into it: those run, stopping at the last
        one's target (as the moves already under way would on the sim), then the refusal is raised."""
        try:
            yield
        except BackendError:
            self._send_pending()
            raise

    def _queue(self, waypoint: Waypoint, target: Pose) -> None:
        """Buffer a move that blends into the next; send the path once a move stops at its target.
        A radius is cut to half of either neighbouring move (the controller refuses overlapping
        blends), and the ball it may cut through is checked like every target."""
        if self._pending:
            before, corner = self._pending[-1]
            start = self._pending[-2][1] if len(self._pending) > 1 else self._from_robot(self._arm.tcp_pose())
            legs = (float(np.linalg.norm(target.position - corner.position)), float(np.linalg.norm(corner.position - start.position)))
            radius = min(before.blend_m, *(leg / 2 for leg in legs))
            for axis in np.vstack([np.eye(3), -np.eye(3)]):
                self._check_travel(corner.with_position(corner.position + axis * radius))
            self._pending[-1] = (replace(before, blend_m=radius), corner)
        self._pending.append((waypoint, target))
        if waypoint.blend_m <= 0:
            self._send_pending()

    def _send_pending(self) -> None:
        """Run what is buffered, the last move stopping at its target: one move as itself, several as
        one blended path. Every command but a move sends it first."""
        if not self._pending:
            return
        waypoints = [waypoint for waypoint, _ in self._pending]
        waypoints[-1] = replace(waypoints[-1], blend_m=0.0)
        self._pending.clear()
        if len(waypoints) > 1:
            self._arm.move_path(waypoints)
        elif waypoints[0].joint:
            self._arm.move_joint(waypoints[0].target, waypoints[0].speed, waypoints[0].acceleration)
        else:
            self._arm.move_linear(waypoints[0].target, waypoints[0].speed, waypoints[0].acceleration)

    def move_joint(self, target: Pose, blend_m: float = 0.0) -> None:
        """moveJ from where the arm stands or will stand: the joints' path through the cell's UR5e
        kinematics is checked like every move (each point of it) before anything is sent, and the
        leading joint's speed and acceleration are those that keep every joint inside `motion`'s
        limits (the sim's profile); with `blend_m`, held back and blended like a line."""
        with self._refusal_ends_the_path():
            self._checked_joint_move(target, blend_m)

    def _checked_joint_move(self, target: Pose, blend_m: float) -> None:
        self._check_travel(target)
        motion = self._cell.motion
        here = self._planned_pose()
        try:
            q_start = self._kinematics.joints_for(here)
            q_end = self._kinematics.joints_for(target, q_start)
        except Unreachable as exc:
            raise BackendError(f"refused a joint move to {np.round(target.position / MM, 3).tolist()} mm: {exc}") from None
        for s in np.linspace(0.0, 1.0, 33)[1:-1]:
            point = self._kinematics.tcp_for(q_start + s * (q_end - q_start))
            try:
                self._check_travel(point)
            except BackendError as exc:
                raise BackendError(f"refused a joint move to {np.round(target.position / MM, 3).tolist()} mm: its path "
                                   f"passes {np.round(point.position / MM, 1).tolist()} mm ({exc})") from None
        rates = joint_move_rates(self._kinematics, q_start, q_end, motion.joint_speed_rad_s, motion.joint_acceleration_rad_s2,
                                 motion.tcp_speed_mm_s * MM)
        speed, acceleration = leading_joint_limits(q_end - q_start, rates)
        self._queue(Waypoint(self._to_robot(target), True, min(speed, PATH_JOINT_SPEED_MAX), acceleration, blend_m), target)

    def start_move_linear(self, target: Pose, fine: bool = False, speed_m_s: float | None = None) -> None:
        """Checked like every move, then commanded without waiting (continuous servoing, collection in motion)."""
        self._check_travel(target)
        self._send_pending()
        speed, acceleration = line_rates(self._kinematics, self._cell.motion, None, target, fine)  # it may take over a moving arm: the fixed figures
        self._arm.start_move(self._to_robot(target), speed if speed_m_s is None else min(speed, speed_m_s), acceleration)

    def wait_for_motion(self, within_m: float = 0.0) -> None:
        self._send_pending()
        self._arm.wait_for_motion(within_m)

    def tcp_pose_at(self, timestamp_s: float) -> Pose:
        """The arm's reported pose at an instant of the cell's clock (the host's monotonic clock less
        the connect time, the clock the frames are stamped on), from the controller's own stamps
        mapped onto it (ur/pose_sampler.py)."""
        return self._from_robot(self._arm.pose_at(timestamp_s + self._t0))

    def zero_force_sensor(self) -> None:
        self._send_pending()
        self._arm.zero_force_sensor()

    def contact_response(self) -> ContactResponse:
        robot = self._settings.robot
        return ContactResponse(robot.probe_speed_mm_s * MM, robot.contact_detect_s, robot.stop_acceleration_mm_s2 * MM)

    def attempt_insertion(
        self, start: Pose, direction: Vector, travel_m: float, depth_m: float, force_threshold_n: float,
        descent: Descent | None = None,
    ) -> InsertionAttempt:
        """A guarded linear move per speed of the descent (`core.probing`): the approach, the
        contact band at the contact speed, the rest of the depth."""
        robot = self._settings.robot
        axis = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        bottom = descent_target(start, direction, travel_m + depth_m)
        self._check_travel(bottom)
        self.move_linear(start, fine=True)
        approach = robot.probe_speed_mm_s * MM
        legs = [(end, speed) for _, end, speed in legs_of(descent, travel_m + depth_m, approach)]
        accel = robot.probe_acceleration_mm_s2 * MM
        for index, (until, speed) in enumerate(legs):
            slower_next = index < len(legs) - 1 and legs[index + 1][1] < speed
            # A slower leg is commanded where this one must begin braking to reach its speed at the
            # boundary, so the arm does not stop between; a faster one not before the boundary.
            within = (speed**2 - legs[index + 1][1] ** 2) / (2 * accel) + speed * robot.contact_detect_s if slower_next else 0.0
            contact = self._arm.guarded_move(
                self._to_robot(descent_target(start, direction, until)), speed, accel, force_threshold_n, within
            )
            if contact is not None:
                self.move_linear(start, fine=True)
                return _stub_attempt(contact, start.position, axis)
        reached = float(np.dot(self.tcp_pose().position - start.position, axis))
        return InsertionAttempt(True, 0.0, reached)

    # -- gripper ---------------------------------------------------------------------------
    def gripper_close(self) -> bool:
        self._send_pending()
        self._holding = self._gripper_action(self._settings.gripper.closed_position) == OBJECT_CLOSING_CONTACT
        return self._holding

    def gripper_open(self, width_m: float | None = None) -> None:
        """Fully (`gripper.open_position`), or to `width_m` through the gripper's commissioned
        `width_map` (fully without one). Fingers that hold nothing open while the arm moves on (the
        opening before a grasp runs during the move to the feeder); fingers that let go of a part
        wait for the arm to stand, and the arm for them."""
        settings = self._settings.gripper
        position = settings.open_position if width_m is None else settings.position_for(width_m / MM)
        if self._holding or width_m is None:
            self._send_pending()
            self._gripper_action(position)
        else:
            self._gripper_action(position, wait=False)
        self._holding = False

    # -- cameras ---------------------------------------------------------------------------
    def camera_clock_uncertainty_s(self) -> dict[str, float | None]:
        return {name: getattr(camera, "clock_uncertainty_s", None) for name, camera in self._cameras.items()}

    def capture(self, windows: dict[str, PixelWindow], settle_to_mm: float | None = None) -> dict[str, Frame]:
        # no commissioned vibration mode on this backend yet: the exposure starts when asked
        self._send_pending()
        self._arm.check()
        return capture_all(self._cameras, windows, self.now, together=self._cell.camera_capture == "together", pool=self._grab_pool)


def create_ur_backend(request: BackendRequest) -> URBackend:
    settings, cell = request.settings, request.cell
    if not isinstance(settings, URBackendConfig):
        raise ConfigError(request.cell_path, "backend", "the UR backend needs a UR backend section")
    if request.world_changes:
        raise ConfigError(request.cell_path, "backend.type", f"world changes ({', '.join(request.world_changes)}) need a simulated cell, not a real UR arm")
    missing = [camera.name for camera in cell.cameras if camera.name not in settings.cameras]
    if missing:
        raise ConfigError(request.cell_path, "backend.cameras", f"no source for camera(s) {missing}; give each a device, file or URL")
    return URBackend(cell, settings, list(request.recipes.values()))


def _stub_attempt(contact: ContactReading, start: np.ndarray, axis: np.ndarray) -> InsertionAttempt:
    """What a stop on the board showed: the peak force (at rest), where the tips touched and the
    stack's stiffness, from the force's rise between the crossing and the rest."""
    crossed = float(np.dot(np.asarray(contact.crossed_at) - start, axis))
    rest = float(np.dot(np.asarray(contact.rest_at) - start, axis))
    peak = max(contact.crossed_force_n, contact.rest_force_n)
    if rest - crossed < 1e-6 or contact.rest_force_n <= contact.crossed_force_n:
        return InsertionAttempt(False, peak, rest)
    stiffness = (contact.rest_force_n - contact.crossed_force_n) / (rest - crossed)
    return InsertionAttempt(False, peak, rest, touch_m=crossed - contact.crossed_force_n / stiffness, stiffness_n_per_m=stiffness)
