"""The sim backend: the cell protocol over a SAPIEN scene, a geometric contact model and a clock."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from core.backend import BackendRequest, ContactResponse, Descent, Frame, InsertionAttempt, PixelWindow
from core.cell_config import CellConfig, Intrinsics
from core.charuco import CharucoBoardSpec
from core.errors import BackendError, CellError, ConfigError
from core.geometry import MM, Pose, Vector, inplane_basis, rotation_from_axis_angle
from core.plan import CyclePlan, board_from_component
from core.recipe import Recipe, check_board_layout
from core.ur_kinematics import ArmModel, Unreachable, line_rates, peak_joint_acceleration
from sim.blending import BlendedMove
from sim.board_print import board_print
from sim.config import Shift, SimBackendConfig, parse_shift
from sim.contact import LeadGeometry, centering_correction, euler_load_n, hole_centres, pin_tips, probe, success_region
from sim.descent import DescentProfile, segments
from sim.joint_motion import JointMove
from sim.motion import LinearMove, trapezoid_time
from sim.noise import add_sensor_noise, reached_position, reported_position
from sim.optics import LensMap, lens_map, through_lens
from sim.recording import SimTruthRecorder
from sim.scene import FixtureScene
from sim.truth import (
    BoardTruth,
    LightingTruth,
    sample_board,
    sample_camera,
    sample_in_hand,
    sample_leads,
    sample_lighting,
)
from sim.vibration import ResidualVibration
from sim.yielding import YieldingWorker

logger = logging.getLogger(__name__)

FEEDER_CAPTURE_RADIUS_M = 2.0 * MM
EXPOSURES_REMEMBERED = 4096  # frames whose true pose at exposure the truth recorder can still look up (a collection's two cameras)
FULLY_OPEN_M = 85.0 * MM  # Robotiq 2F-85's stroke
BLEND_MARGIN = 1.001  # a blend's summed joint accelerations, sampled every 2 ms, against the limits (rounding apart)
SUCCESS_REGION_REACH_M = 0.5 * MM  # around the leads' centroid on the holes': where the truth looks for the success region
SUCCESS_REGION_STEP_M = 0.005 * MM


@dataclass
class HeldPart:
    recipe: Recipe
    tcp_from_part: Pose
    leads: LeadGeometry = LeadGeometry()  # bent leads and their lengths, as this part really has them
    damaged: bool = False  # a lead buckled under the probe: it goes into no hole any more
    insertable: bool = True  # the simulator's truth: some in-plane TCP position inserts it (at grasp)

    @property
    def tip_offsets(self) -> Vector | None:
        return self.leads.tip_offsets


class SimBackend:
    """Simulated cell. No rendering work happens before connect()."""

    def __init__(self, cell: CellConfig, settings: SimBackendConfig, recipes: Sequence[Recipe], rng: np.random.Generator) -> None:
        self._cell = cell
        self._settings = settings
        self._recipes = list(recipes)
        # Separate streams: capturing frames (render noise) and the arm's scatter (which depends on how
        # many moves a cycle makes) must not change the world's draws.
        self._rng, self._render_rng, self._motion_rng, self._print_rng = rng.spawn(4)
        # How the cameras really sit is a property of the cell, not of a run: drawn from the cell's seed.
        self._cell_rng = np.random.default_rng([settings.cell_seed, 0]).spawn(2)[0]
        self._time_s = 0.0
        self._motion_end_s = 0.0  # the last move's profile and settling are over
        self._move: LinearMove | JointMove | BlendedMove | None = None
        self._recent_moves: list[LinearMove | JointMove | BlendedMove] = []
        self._arm_model = ArmModel(tuple(float(v) * MM for v in cell.workspace.robot_base_mm), cell.motion.tool_length_mm * MM)  # type: ignore[arg-type]
        self._tcp = Pose(np.array([cell.board.position_mm[0] * MM, cell.board.position_mm[1] * MM, 0.25]))
        self._held: HeldPart | None = None
        self._gripper_tool: str | None = None
        self._gripper_opened = False  # open, and nothing since: opening it again moves nothing
        self._finger_width_m: float | None = None  # between the fingers where last opened to a width (None: fully open or shut)
        self._gripper_ready_s = 0.0  # a pre-grasp opening still under way until then
        self._blend_from: LinearMove | JointMove | BlendedMove | None = None  # a move the next one blends into
        self._inserted: dict[str, Pose] = {}
        self._board: BoardTruth | None = None
        self._lighting: LightingTruth | None = None
        self._cameras: dict[str, Pose] = {}
        self._scene: FixtureScene | None = None
        self._world_worker: YieldingWorker | None = None  # renders and prints, below the controller's priority
        self._focus_m: dict[str, float] = {}  # where each lens was focused, along its axis
        self._lens_maps: dict[tuple[str, PixelWindow], LensMap] = {}
        self._last_centered_tcp: Vector | None = None
        self._last_grasp_insertable: bool | None = None
        self._grasp_centered_tcp: Vector | None = None  # as grasped, before any slip in the fingers
        self._grasp_region: Vector | None = None  # the TCP positions at which the part as grasped inserts
        self._exposed_at: dict[tuple[str, float], Vector] = {}  # (camera, stamp): the tool's true position mid-exposure
        self.rejected_parts = 0
        self.dropped_parts = 0
        self._grasps = 0
        self._pending_shifts = sorted(settings.shifts, key=lambda shift: shift.after_grasps)
        self._light_shift: Shift | None = None
        self._calibration_mount: Pose | None = None  # tcp_from_board while the arm holds a calibration board
        self._vibration = ResidualVibration(settings.vibration)
        u = settings.uncertainty
        # the controller's estimate of the arm's clock against the cameras': off by this for the whole run
        self._pose_clock_error_s = float(self._motion_rng.normal(0.0, u.pose_clock_offset_std_s)) if u.pose_clock_offset_std_s > 0 else 0.0
        self.damaged_parts = 0
        self._fault: str | None = None  # a force above the limit: the cell cannot go on
        self.uninsertable_grasps = 0

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        if self._scene is not None:
            return
        u = self._settings.uncertainty
        built = self._settings.as_built_cameras or {}
        unknown = set(built) - {cam.name for cam in self._cell.cameras}
        if unknown:
            raise BackendError(f"sim backend: as_built_cameras names camera(s) {sorted(unknown)} the cell does not have")
        self._cameras = {
            cam.name: sample_camera(built.get(cam.name, cam.extrinsics).cell_from_camera(), u, self._cell_rng) for cam in self._cell.cameras
        }
        self._focus_m = {name: _focus_on_board(pose, self._cell) for name, pose in self._cameras.items()}
        self._world_worker = YieldingWorker(self._settings.simulator_nice)
        self._scene = self._world_worker.run(
            lambda: FixtureScene(self._settings, self._recipes, self._cell.board.size_mm, self._cell.board.cell_from_board().position))
        if self._settings.placed_calibration_board is not None:
            self._show_printed_board()
        self._new_board()

    def disconnect(self) -> None:
        self._scene = None
        if self._world_worker is not None:
            self._world_worker.close()
            self._world_worker = None

    # -- calibration -------------------------------------------------------------------------
    def hold_calibration_board(self, spec: CharucoBoardSpec, tcp_from_board: Pose) -> None:
        """From now on the arm holds the simulated cell's own board (`calibration_board`, printed at
        40 px/mm, finer than any camera here resolves), mounted as `tcp_from_board` says; `spec`
        is what the controller believes the board is, and the simulator does not use it."""
        if self._scene is None:
            raise BackendError("sim backend: hold_calibration_board() before connect()")
        self._show_printed_board()
        self._calibration_mount = tcp_from_board

    def _show_printed_board(self) -> None:
        assert self._scene is not None
        printed = self._settings.calibration_board
        self._scene.show_calibration_board(printed.image(px_per_mm=40.0), printed.size_m)

    def release_calibration_board(self) -> None:
        if self._scene is not None and self._settings.placed_calibration_board is None:
            self._scene.show_calibration_board(None)
        self._calibration_mount = None

    def true_camera_poses(self) -> dict[str, Pose]:
        """Where the cameras really are (the controller never sees this; `cell calibrate` in the
        sim compares its result with it)."""
        return dict(self._cameras)

    def stop(self) -> None:
        """Motions are instantaneous in wall time; nothing is ever in progress to stop."""

    # -- clock -----------------------------------------------------------------------------
    def now(self) -> float:
        return self._time_s

    def account_compute(self, seconds: float) -> None:
        if self._settings.time_model.charge_compute_time:
            self._time_s += max(0.0, seconds)

    # -- motion ----------------------------------------------------------------------------
    def tcp_pose(self) -> Pose:
        """The pose the arm reports: where it is, give or take its encoders' view of it."""
        here = self._pose_at(self._time_s)
        return here.with_position(reported_position(here.position, self._settings.arm, self._motion_rng))

    def move_linear(self, target: Pose, fine: bool = False, blend_m: float = 0.0) -> None:
        self._drop_ended_blend()
        if self._blend_from is not None:
            self._blend_into(self._planned_linear(self._blend_from.end, target, fine), blend_m)
            return
        self.start_move_linear(target, fine)
        self._end_or_blend(blend_m)

    def _planned_linear(self, start: Pose, target: Pose, fine: bool) -> LinearMove:
        speed, accel = line_rates(self._arm_model, self._cell.motion, start, target, fine)
        reached = target.with_position(reached_position(target.position, self._settings.arm, self._motion_rng))
        return LinearMove(start, reached, self._time_s, speed, accel, (0.0, 0.0, 0.0), target)

    def _blend_into(self, second: LinearMove | JointMove, blend_m: float) -> None:
        """The move starts now, from where the last one ends; the arm follows both at once until the last is over."""
        first = self._blend_from
        assert first is not None
        self._blend_from = None
        start = self._feasible_blend_start(first, second)
        if start is None:  # no overlap keeps the joints inside their limits: the last move ends first
            self._time_s = max(self._time_s, self._motion_end_s)
            self._commit(replace(second, start_s=self._time_s))
        else:
            self._time_s = max(self._time_s, start)
            self._commit(BlendedMove(first, replace(second, start_s=start)))
        self._end_or_blend(blend_m)

    def _feasible_blend_start(self, first: LinearMove | JointMove | BlendedMove, second: LinearMove | JointMove) -> float | None:
        """The earliest start of `second`, from when it was commanded, at which the two moves' summed
        joint accelerations stay inside the arm's limits (a later start overlaps less); None: none does."""
        limits = np.asarray(self._cell.motion.joint_acceleration_rad_s2)

        def fits(start: float) -> bool:
            blend = BlendedMove(first, replace(second, start_s=start))
            peak = peak_joint_acceleration(self._arm_model, blend.pose_at, start - 0.006, first.end_s + 0.006, step_s=0.002)
            return bool(np.all(peak <= BLEND_MARGIN * limits))

        earliest, latest = second.start_s, first.end_s
        if fits(earliest):
            return earliest
        for _ in range(6):
            middle = 0.5 * (earliest + latest)
            earliest, latest = (earliest, middle) if fits(middle) else (middle, latest)
        return latest if latest < first.end_s and fits(latest) else None

    def _commit(self, move: LinearMove | JointMove | BlendedMove) -> None:
        self._move = move
        self._recent_moves = [*self._recent_moves[-7:], move]
        self._vibration.commanded(move)
        self._motion_end_s = move.end_s + self._settings.time_model.settle_s
        if self._held is not None and self._held.recipe.name in self._inserted:
            del self._inserted[self._held.recipe.name]
        self._tcp = move.end

    def _drop_ended_blend(self) -> None:
        """A move the clock has passed the end of (a capture waited for it) blends into nothing."""
        if self._blend_from is not None and self._blend_from.end_s <= self._time_s:
            self._finish_motion()

    def _end_or_blend(self, blend_m: float) -> None:
        """Until the move ends, or, with a blend radius, until the arm is that near its end: the next
        move blends in there (any other command first lets this one finish)."""
        move = self._move
        if blend_m <= 0 or move is None:
            self._finish_motion()
            return
        end = move.end.position
        t, step = self._time_s, 0.001
        while t < move.end_s and float(np.linalg.norm(move.pose_at(t).position - end)) > blend_m:
            t += step
        if t >= move.end_s:
            self._finish_motion()
            return
        self._time_s = max(self._time_s, t)
        self._blend_from = move

    def move_joint(self, target: Pose, blend_m: float = 0.0) -> None:
        """A joint-space move (a UR's moveJ): the joints' inverse kinematics at both ends, every joint
        at its limits along one scaled profile; the TCP's path is checked against the workspace."""
        motion, tm = self._cell.motion, self._settings.time_model
        self._drop_ended_blend()
        blending = self._blend_from
        if blending is None:
            self._finish_motion()
            self._time_s += tm.command_latency_s
        here = self._pose_at(self._time_s) if blending is None else blending.end
        if float(np.linalg.norm(target.position - here.position)) <= 0:
            self._finish_motion()
            return
        try:
            q_start = self._arm_model.joints_for(here)
            q_end = self._arm_model.joints_for(target, q_start)
        except Unreachable as exc:
            raise BackendError(f"sim backend: a joint move to {np.round(target.position / MM, 3).tolist()} mm: {exc}") from None
        reached = target.with_position(reached_position(target.position, self._settings.arm, self._motion_rng))
        move = JointMove(here, reached, self._time_s, self._arm_model, tuple(q_start), tuple(q_end),
                         motion.joint_speed_rad_s, tuple(motion.joint_acceleration_rad_s2), motion.tcp_speed_mm_s * MM)
        for point in move.path():
            outside = self._cell.workspace.outside(point / MM)
            if outside is not None:
                raise BackendError(f"sim backend: a joint move to {np.round(target.position / MM, 3).tolist()} mm passes "
                                   f"{np.round(point / MM, 1).tolist()} mm: {outside}")
        if blending is not None:
            self._blend_into(move, blend_m)
            return
        self._commit(move)
        self._end_or_blend(blend_m)

    def start_move_linear(self, target: Pose, fine: bool = False, speed_m_s: float | None = None) -> None:
        """Command a move and return while the arm is still on its way (the clock runs on with the
        next calls): a capture then exposes a moving part. A move commanded during another takes
        over when the command arrives, from where the arm is then and with its velocity."""
        tm = self._settings.time_model
        self._blend_from = None  # this one takes over instead
        self._time_s += tm.command_latency_s
        here = self._pose_at(self._time_s)
        velocity = self._move.velocity_at(self._time_s) if self._move is not None else np.zeros(3)
        distance = float(np.linalg.norm(target.position - here.position))
        if distance <= 0 and not np.any(velocity):
            return
        speed, accel = line_rates(self._arm_model, self._cell.motion, None if np.any(velocity) else here, target, fine)
        if speed_m_s is not None:
            speed = min(speed, speed_m_s)
        reached = target.with_position(reached_position(target.position, self._settings.arm, self._motion_rng))
        self._move = LinearMove(here, reached, self._time_s, speed, accel, tuple(float(v) for v in velocity), target)  # type: ignore[arg-type]
        self._recent_moves = [*self._recent_moves[-7:], self._move]
        self._vibration.commanded(self._move)
        self._motion_end_s = self._move.end_s + tm.settle_s
        if self._held is not None and self._held.recipe.name in self._inserted and distance > 1e-9:
            del self._inserted[self._held.recipe.name]
        self._tcp = reached

    def _finish_motion(self) -> None:
        self._blend_from = None
        self._time_s = max(self._time_s, self._motion_end_s)

    def wait_for_motion(self, within_m: float = 0.0) -> None:
        move = self._move
        if within_m <= 0 or move is None or self._time_s >= move.end_s:
            self._finish_motion()
            return
        step = 0.0005  # the arm's state as a 500 Hz controller reports it, a little finer
        t = self._time_s
        while t < move.end_s and float(np.linalg.norm(move.pose_at(t).position - move.end.position)) > within_m:
            t += step
        self._time_s = min(max(self._time_s, t), self._motion_end_s)

    def tcp_pose_at(self, timestamp_s: float) -> Pose:
        """The pose the arm reported at a past instant (as a pose stream would give it)."""
        if timestamp_s > self._time_s + 1e-9:
            raise BackendError(f"sim backend: no pose at {timestamp_s:.6f} s, later than now ({self._time_s:.6f} s)")
        here = self._pose_at(min(timestamp_s + self._pose_clock_error_s, self._time_s))
        return here.with_position(reported_position(here.position, self._settings.arm, self._motion_rng))

    def _seen_pose_at(self, t: float) -> Pose:
        """Where the tool really is at `t`: the joints' pose and the structure's vibration on top."""
        here = self._pose_at(t)
        if not self._vibration.active:
            return here
        return here.with_position(here.position + self._vibration.offset_at(t))

    def _pose_at(self, t: float) -> Pose:
        if self._move is None or t >= self._move.end_s:
            return self._tcp
        for move in reversed(self._recent_moves):  # a move that another replaced still says where the arm was
            if move.start_s <= t:
                return move.pose_at(t)
        return self._move.pose_at(t)

    def zero_force_sensor(self) -> None:
        self._finish_motion()
        self._time_s += 0.05

    def contact_response(self) -> ContactResponse:
        tm = self._settings.time_model
        return ContactResponse(tm.probe_speed_mm_s * MM, tm.contact_detect_s, tm.probe_acceleration_mm_s2 * MM)

    def attempt_insertion(
        self, start: Pose, direction: Vector, travel_m: float, depth_m: float, force_threshold_n: float,
        descent: Descent | None = None,
    ) -> InsertionAttempt:
        self.move_linear(start, fine=True)
        at = self._tcp  # where the arm really is when the descent starts
        tm = self._settings.time_model
        speed, accel = tm.probe_speed_mm_s * MM, tm.probe_acceleration_mm_s2 * MM
        axis = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        profile = DescentProfile(segments(travel_m + depth_m, speed, descent), accel)
        self._time_s += tm.command_latency_s
        if self._held is None or self._board is None:
            self._time_s += profile.time_to(travel_m + depth_m)
            self._tcp = at.with_position(at.position + axis * (travel_m + depth_m))
            return InsertionAttempt(False, 0.0, travel_m + depth_m)
        recipe, held, board = self._held.recipe, self._held, self._board
        holes = hole_centres(recipe, board.cell_from_board, board.hole_errors[recipe.name])
        diameters = None if board.hole_diameters is None else board.hole_diameters[recipe.name]
        contact_s = self._time_s + profile.time_to(travel_m)  # the tips reach the board
        vibration = self._vibration.offset_at(contact_s) if self._vibration.active else np.zeros(3)
        part = at.with_position(at.position + vibration - axis * float(vibration @ axis)) @ held.tcp_from_part
        outcome = probe(recipe, part, holes, axis, self._settings.contact, force_threshold_n, held.leads, diameters)
        if outcome.inserted and not held.damaged:
            self._time_s += profile.time_to(travel_m + depth_m) + tm.contact_detect_s
            self._tcp = at.with_position(at.position + axis * (travel_m + depth_m))
            self._motion_end_s = self._time_s
            self._inserted[recipe.name] = self._tcp @ held.tcp_from_part
            return InsertionAttempt(True, outcome.guide_force_n, travel_m + depth_m)
        tips = part.apply(pin_tips(recipe, held.leads.tip_offsets, held.leads.length_deltas))
        touch = float(np.min((holes[0] - tips) @ axis))  # the first tip on the board's surface
        contact = self._settings.contact
        stiffness = contact.stiffness_n_per_mm * 1000.0
        crossing = touch + force_threshold_n / stiffness
        crossing_speed, touch_speed = profile.speed_at(crossing), profile.speed_at(touch)
        overshoot = crossing_speed * tm.contact_detect_s + crossing_speed**2 / (2 * accel)
        damping = 2 * contact.damping_ratio * math.sqrt(stiffness * contact.moving_mass_kg)
        peak = force_threshold_n + stiffness * overshoot + damping * touch_speed
        stop = crossing + overshoot
        self._time_s += profile.time_to(crossing) + tm.contact_detect_s
        self._time_s += crossing_speed / accel  # braking from where it detected
        self._stub(held, max(outcome.stubbed, 1), peak)
        if peak > self._settings.max_force_n:
            self._tcp = at.with_position(at.position + axis * stop)
            self._motion_end_s = self._time_s
            self._fault = (f"force {peak:.1f} N above the limit backend.max_force_n = {self._settings.max_force_n} N "
                           f"(a stub at {crossing_speed / MM:.1f} mm/s against {contact.stiffness_n_per_mm:g} N/mm; not recovered automatically)")
            raise BackendError(f"sim backend: {self._fault}")
        self._time_s += tm.command_latency_s + trapezoid_time(stop, speed, accel)  # back up to the start
        self._motion_end_s = self._time_s
        return InsertionAttempt(False, peak, stop, touch_m=touch, stiffness_n_per_m=stiffness)

    def fault(self) -> str | None:
        return self._fault

    def _stub(self, held: HeldPart, stubbed: int, peak: float) -> None:
        """The probe stopped on the board at `peak` newtons: what that did to the leads that bore
        it, and the part's slip in the fingers."""
        contact, u = self._settings.contact, self._settings.uncertainty
        if contact.buckling and not held.damaged:
            modulus = contact.modulus_n_per_mm2(held.recipe.name)
            lengths = [pin.length_mm * MM for pin in held.recipe.pins]
            if held.leads.length_deltas is not None:
                lengths = [length + float(delta) for length, delta in zip(lengths, held.leads.length_deltas, strict=True)]
            weakest = min(euler_load_n(pin, modulus, length) for pin, length in zip(held.recipe.pins, lengths, strict=True))
            if peak / stubbed > weakest:
                held.damaged = True
                self.damaged_parts += 1
                logger.info("sim: a lead of %s buckled at %.1f N (its Euler load %.1f N)", held.recipe.name, peak / stubbed, weakest)
        if u.slip_per_stub_std_mm > 0:
            slip = np.append(self._motion_rng.normal(0.0, u.slip_per_stub_std_mm * MM, size=2), 0.0)
            held.tcp_from_part = Pose(held.tcp_from_part.position + slip, held.tcp_from_part.rotation)
            if self._last_centered_tcp is not None:  # the part moved in the fingers: the TCP that centres it moves back
                self._last_centered_tcp = self._last_centered_tcp - self._tcp.rotation @ slip

    # -- gripper ---------------------------------------------------------------------------
    def gripper_close(self) -> bool:
        self._finish_motion()
        model = self._settings.time_model
        self._time_s = max(self._time_s, self._gripper_ready_s)
        recipe = self._held.recipe if self._held is not None else self._recipe_at_feeder()
        if self._finger_width_m is None:
            self._time_s += model.gripper_s
        else:  # from where the fingers stand to the part's body, or shut on nothing
            closed_to = recipe.body.grip_width_mm * MM if recipe is not None else 0.0
            self._time_s += max(self._finger_width_m - closed_to, 0.0) / (model.gripper_speed_mm_s * MM) + model.gripper_detect_s
        self._finger_width_m = 0.0 if self._finger_width_m is not None else None
        self._gripper_opened = False
        if self._held is not None:
            return True
        if recipe is None:
            return False
        if self._rng.uniform() < self._settings.uncertainty.grasp_failure_probability:
            logger.debug("sim: misfeed, no %s under the gripper", recipe.name)
            return False
        if recipe.name in self._inserted:  # a board takes each component once: this one is for the next board
            self._new_board()
        self._held = HeldPart(recipe, sample_in_hand(self._settings.uncertainty, self._rng))
        self._held.leads = sample_leads(recipe, self._settings.uncertainty, self._rng)
        if self._scene is not None:
            self._scene.shape_leads(recipe, self._held.leads.tip_offsets, self._held.leads.length_deltas)
        self._gripper_tool = recipe.name
        self._grasps += 1
        self._apply_due_shifts()
        self._remember_center(recipe)
        self._finger_width_m = recipe.body.grip_width_mm * MM if self._finger_width_m is not None else None
        return True

    def gripper_open(self, width_m: float | None = None) -> None:
        if width_m is None or self._held is not None:  # fingers that let go of a part wait for the arm to stand
            self._finish_motion()
        model = self._settings.time_model
        if width_m is None:
            self._time_s += model.gripper_status_s if self._gripper_opened and self._finger_width_m is None else model.gripper_s
            self._finger_width_m = None
        else:
            travel = abs(width_m - (self._finger_width_m if self._finger_width_m is not None else FULLY_OPEN_M))
            took = (travel / (model.gripper_speed_mm_s * MM) + model.gripper_detect_s) if travel > 1e-9 else model.gripper_status_s
            self._finger_width_m = width_m
            if self._held is None:  # nothing to let go of: the arm need not wait for the fingers
                self._time_s += model.command_latency_s
                self._gripper_ready_s = self._time_s + took
            else:
                self._time_s += took
        self._gripper_opened = True
        if self._held is None:
            return
        name = self._held.recipe.name
        if name not in self._inserted:
            reject = np.asarray(self._cell.reject_position_mm) * MM
            if np.linalg.norm(self._tcp.position - reject) < 20 * MM:
                self.rejected_parts += 1
            else:
                self.dropped_parts += 1
                logger.warning("sim: %s released outside the board and the reject bin", name)
        self._held = None

    def _recipe_at_feeder(self) -> Recipe | None:
        for recipe in self._recipes:
            pick = np.asarray(recipe.feeder.pick_position_mm) * MM
            if np.linalg.norm(self._tcp.position - pick) < FEEDER_CAPTURE_RADIUS_M:
                return recipe
        return None

    # -- cameras ---------------------------------------------------------------------------
    def capture(self, windows: dict[str, PixelWindow], settle_to_mm: float | None = None) -> dict[str, Frame]:
        if self._scene is None:
            raise BackendError("sim backend: capture() before connect()")
        unknown = set(windows) - set(self._cameras)
        if unknown:
            raise BackendError(f"sim backend: unknown camera(s) {sorted(unknown)}")
        tm = self._settings.time_model
        if self._time_s >= self._motion_end_s:  # after a move, not during one: no exposure while it shakes
            self._time_s = max(self._time_s, self._motion_end_s + tm.capture_settle_s)
            settled_to_mm = tm.capture_settle_to_mm if settle_to_mm is None or tm.capture_settle_to_mm is None \
                else max(settle_to_mm, tm.capture_settle_to_mm)
            if settled_to_mm is not None:
                self._time_s = self._vibration.settled_after(self._time_s, settled_to_mm * MM)
        started = self._time_s
        assert self._lighting is not None
        flicker = 1.0 + self._render_rng.normal(0.0, 0.01)
        ambient, key, tint = self._lighting.ambient * flicker, self._lighting.key * flicker, self._lighting.tint
        if self._light_shift is not None:
            shift = self._light_shift
            ambient, key = ambient * shift.ambient_scale, key * shift.key_scale
            tint = (tint[0] * shift.tint[0], tint[1] * shift.tint[1], tint[2] * shift.tint[2])
        self._scene.set_lighting(ambient, key, tint, self._lighting.key_direction)
        calibration = {cam.name: cam for cam in self._cell.cameras}
        frames = {}
        sizes = {name: (w.width, w.height) for name, w in windows.items()}
        together = self._cell.camera_capture == "together"
        times = tm.frame_times_s(sizes, together)
        assert self._world_worker is not None
        for name, (exposed_after, received_after) in times.items():
            window, exposed, exposure_s = windows[name], started + exposed_after, tm.camera_timing(name).exposure_s
            image = self._world_worker.run(self._sensed_exposure, name, calibration[name].intrinsics, window, exposed, exposed + exposure_s)
            stamp_error = self._stamp_error_s()
            frames[name] = Frame(name, image, window, exposed + stamp_error, started + received_after, exposure_s)
            self._remember_exposure(name, exposed + stamp_error, self._seen_pose_at(exposed + exposure_s / 2).position)
        self._time_s = started + max((received for _, received in times.values()), default=0.0)
        return frames

    def _remember_exposure(self, camera: str, stamped_s: float, seen: Vector) -> None:
        self._exposed_at[(camera, round(stamped_s, 9))] = seen
        while len(self._exposed_at) > EXPOSURES_REMEMBERED:
            del self._exposed_at[next(iter(self._exposed_at))]

    def true_tcp_at_exposure(self, camera: str, stamped_s: float) -> Vector | None:
        """Where the tool really was in the middle of a recent frame's exposure, the frame named by its
        camera and its stamp (truth, never for the controller)."""
        return self._exposed_at.get((camera, round(stamped_s, 9)))

    def _stamp_error_s(self) -> float:
        """How far a frame's stamped exposure start is from the truth (the camera's clock, its
        trigger's jitter and the host's mapping of it)."""
        u = self._settings.uncertainty
        std = u.triggered_stamp_std_s if self._settings.time_model.trigger == "hardware" else u.exposure_stamp_std_s
        return float(self._render_rng.normal(0.0, std)) if std > 0 else 0.0

    def _sensed_exposure(self, camera: str, intrinsics: Intrinsics, window: PixelWindow, start_s: float, end_s: float) -> NDArray[np.uint8]:
        return add_sensor_noise(self._render_exposure(camera, intrinsics, window, start_s, end_s), self._settings.sensor, self._render_rng)

    def _render_exposure(self, camera: str, intrinsics: Intrinsics, window: PixelWindow, start_s: float, end_s: float) -> NDArray[np.uint8]:
        """What the sensor integrates from `start_s` to `end_s`: one render at rest, the average of
        renders along the path while the TCP moves (the board and the cameras stay where they are),
        then through the lens (`backend.optics`)."""
        assert self._scene is not None
        cell_from_camera = self._cameras[camera]
        optics = self._settings.optics
        lens = self._lens_map(camera, intrinsics, window) if optics.distorts else None
        rendered = window if lens is None else lens.source
        first, last = self._seen_pose_at(start_s), self._seen_pose_at(end_s)
        depth = max(float(np.linalg.norm(last.position - cell_from_camera.position)), 1e-6)
        motion_px = max(intrinsics.fx, intrinsics.fy) * float(np.linalg.norm(last.position - first.position)) / depth
        samples = self._settings.motion_blur.samples(motion_px)
        instants = [start_s + (end_s - start_s) * (k + 0.5) / samples for k in range(samples)] if samples > 1 else [end_s]
        total: NDArray[np.float64] | None = None
        depth_m: NDArray[np.float64] | None = None
        for instant in instants:
            tcp = self._seen_pose_at(instant)
            parts = dict(self._inserted)
            if self._held is not None:
                parts[self._held.recipe.name] = tcp @ self._held.tcp_from_part
            placed = self._settings.placed_calibration_board
            board = tcp @ self._calibration_mount if self._calibration_mount is not None else (
                None if placed is None else placed.cell_from_board())
            self._scene.place(self._gripper_tool, tcp, parts, board)
            image, depth_m = self._scene.render_with_depth(camera, cell_from_camera, intrinsics, rendered, depth=optics.f_number is not None)
            total = image.astype(np.float64) if total is None else total + image
        assert total is not None
        seen: NDArray[np.floating] = total / samples
        if lens is not None or optics.f_number is not None:
            seen = through_lens(seen.astype(np.float32), depth_m, optics, intrinsics, self._focus_m[camera], lens)
        return np.clip(np.rint(seen), 0, 255).astype(np.uint8)

    def _lens_map(self, camera: str, intrinsics: Intrinsics, window: PixelWindow) -> LensMap:
        key = (camera, window)
        if key not in self._lens_maps:
            if len(self._lens_maps) > 256:
                self._lens_maps.clear()
            self._lens_maps[key] = lens_map(intrinsics, window, self._settings.optics.distortion)
        return self._lens_maps[key]

    # -- world changes the controller is not told about --------------------------------------
    def _apply_due_shifts(self) -> None:
        while self._pending_shifts and self._pending_shifts[0].after_grasps < self._grasps:
            shift = self._pending_shifts.pop(0)
            logger.info("sim: world shift '%s' from grasp %d on", shift.kind, self._grasps)
            if shift.kind == "camera_moved":
                name = shift.camera or self._cell.cameras[0].name
                if name not in self._cameras:
                    raise BackendError(f"sim backend: shift names unknown camera '{name}'")
                pose = self._cameras[name]
                axis = np.random.default_rng([self._settings.cell_seed, 7]).normal(size=3)
                rotation = rotation_from_axis_angle(axis, math.radians(shift.rotation_deg))
                self._cameras[name] = Pose(pose.position + np.asarray(shift.translation_mm) * MM, rotation @ pose.rotation)
            elif shift.kind == "lighting":
                self._light_shift = shift
                if self._scene is not None and shift.lamp_intensity > 0:
                    self._scene.add_lamp(shift.lamp_direction, [shift.lamp_intensity * t for t in shift.tint])
            elif self._scene is not None and self._held is not None:
                self._scene.replace_part_appearance(self._held.recipe, shift.body_color, shift.body_scale)

    # -- truth (never used by the controller) ----------------------------------------------
    def true_centered_tcp(self) -> Vector | None:
        """TCP position that centres the last grasped part's pins on their holes."""
        return self._last_centered_tcp

    def true_tcp_pose(self) -> Pose:
        """Where the arm really is (its reported pose carries the encoders' error)."""
        return self._pose_at(self._time_s)

    def part_counts(self) -> dict[str, int]:
        return {"rejected_parts": self.rejected_parts, "dropped_parts": self.dropped_parts,
                "damaged_parts": self.damaged_parts, "uninsertable_grasps": self.uninsertable_grasps}

    def held_part_insertable(self) -> bool | None:
        """The simulator's truth: can the part in hand go in at all (None: no part in hand)?"""
        return None if self._held is None else (self._held.insertable and not self._held.damaged)

    def truth_recorder(self, plan: CyclePlan) -> SimTruthRecorder:
        return SimTruthRecorder(self.true_centered_tcp, plan.direction, lambda: self._last_grasp_insertable,
                                lambda: self._grasp_centered_tcp, self.true_tcp_at_exposure, lambda: self._grasp_region,
                                SUCCESS_REGION_STEP_M)

    def restart_world(self, rng: np.random.Generator) -> None:
        if self._scene is None:
            raise BackendError("sim backend: restart_world() before connect()")
        self._rng, self._motion_rng = rng, rng.spawn(1)[0]
        self._new_board()

    def _remember_center(self, recipe: Recipe) -> None:
        assert self._board is not None and self._held is not None
        target = recipe.target
        nominal_tcp = self._cell.board.cell_from_board() @ board_from_component(recipe)
        direction = self._cell.board.cell_from_board().rotation @ np.asarray(target.insertion_direction)
        holes = hole_centres(recipe, self._board.cell_from_board, self._board.hole_errors[recipe.name])
        part = nominal_tcp @ self._held.tcp_from_part
        correction = centering_correction(recipe, part, holes, direction, self._held.leads)
        centred = nominal_tcp.position + correction
        diameters = None if self._board.hole_diameters is None else self._board.hole_diameters[recipe.name]
        region = success_region(
            recipe, nominal_tcp.with_position(centred) @ self._held.tcp_from_part, holes, direction, self._settings.contact,
            recipe.spiral.force_threshold_n, self._held.leads, diameters, inplane_basis(direction),
            SUCCESS_REGION_REACH_M, SUCCESS_REGION_STEP_M,
        )
        self._held.insertable = len(region) > 0
        self._last_grasp_insertable = self._held.insertable
        if not self._held.insertable:
            self.uninsertable_grasps += 1
        # the success region's centre: with bent leads or holes off the drawing, not the centroids' match
        self._last_centered_tcp = centred + (region.mean(axis=0) if len(region) else 0.0)
        self._grasp_centered_tcp = self._last_centered_tcp
        self._grasp_region = centred + region

    def load_board(self, already_on_board: Sequence[str] = ()) -> None:
        """The next board in the fixture, with the listed components already in their holes (a board
        whose job was interrupted comes back as it was left)."""
        if self._scene is None:
            raise BackendError("sim backend: load_board() before connect()")
        self._new_board()
        assert self._board is not None
        by_name = {recipe.name: recipe for recipe in self._recipes}
        for name in already_on_board:
            if name not in by_name:
                raise BackendError(f"sim backend: load_board() names '{name}', which is not on this cell's board")
            self._inserted[name] = _seated(by_name[name], self._board)

    def _new_board(self) -> None:
        self._board = sample_board(self._cell, self._recipes, self._settings.uncertainty, self._rng)
        self._lighting = sample_lighting(self._settings.lighting, self._rng, self._settings.uncertainty)
        self._inserted.clear()
        if self._scene is not None and self._world_worker is not None:
            scene, board = self._scene, self._board
            self._world_worker.run(lambda: scene.rebuild_board(board.cell_from_board, board.hole_errors, self._printed_board()))

    def _printed_board(self) -> NDArray[np.uint8] | None:
        optics = self._settings.optics
        if not optics.board_print:
            return None
        registration = self._print_rng.normal(0.0, optics.silkscreen_registration_std_mm, size=2) \
            if optics.silkscreen_registration_std_mm > 0 else np.zeros(2)
        size = (self._cell.board.size_mm[0], self._cell.board.size_mm[1])
        return board_print(self._recipes, size, self._settings.board.color, registration, optics.silkscreen_line_mm, self._print_rng)


def _focus_on_board(cell_from_camera: Pose, cell: CellConfig) -> float:
    """How far along its axis a camera was focused: where the axis meets the board's top face as drawn
    (an integrator focuses on the board), else on the board's centre."""
    axis, origin = cell_from_camera.rotation[:, 2], cell_from_camera.position
    top = cell.board.cell_from_board().position
    if abs(float(axis[2])) > 1e-6:
        along = (float(top[2]) - float(origin[2])) / float(axis[2])
        if along > 0:
            return along
    return float(np.linalg.norm(top - origin))


def _seated(recipe: Recipe, board: BoardTruth) -> Pose:
    """Where a part that sits in its holes is (for the picture of a populated board)."""
    nominal = board_from_component(recipe)
    mean_error = board.hole_errors[recipe.name].mean(axis=0)
    return board.cell_from_board @ nominal.with_position(nominal.position + np.array([mean_error[0], mean_error[1], 0.0]))


def create_sim_backend(request: BackendRequest) -> SimBackend:
    """The simulated cell: the job's recipes plus every footprint the simulated board carries
    (`backend.board_recipes`, checked for pads on top of each other; none for a board job, whose
    components are the whole board), with the world changes of
    `backend.shifts` and those asked for by the job (`KIND@N`)."""
    settings = request.settings
    if not isinstance(settings, SimBackendConfig):
        raise ConfigError(request.cell_path, "backend", "sim backend needs a sim backend section")
    settings = settings.with_tolerances_scaled()
    job = dict(request.recipes)
    names = {recipe.name for recipe in job.values()}
    board = {} if request.whole_board else settings.loaded_board_recipes()
    others = {path: recipe for path, recipe in board.items() if recipe.name not in names}
    check_board_layout({**others, **job})  # the job's recipes last: they are the ones blamed
    try:
        extra = [parse_shift(text) for text in request.world_changes]
    except ValueError as exc:
        raise CellError(str(exc)) from None
    if extra:
        settings = settings.model_copy(update={"shifts": [*settings.shifts, *extra]})
    return SimBackend(request.cell, settings, [*job.values(), *others.values()], request.rng)
