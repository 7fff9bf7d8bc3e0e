"""A UR e-series arm through ur_rtde: bounded connects, asynchronous moves polled with fault checks.

ur_rtde's constructors block (holding the GIL) on a controller that accepts a connection but never
answers, so both ports are probed with plain sockets first. Every move is started asynchronously
and polled: between polls the state is checked (connection, fresh data, protective and emergency
stop, force limit) and a stop request from another thread is honoured."""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import cv2
import numpy as np

from core.backend_worker import leave_behind
from core.errors import BackendError, FaultLatched
from core.geometry import MM, Pose, Vector
from core.pose_stream import PoseStreamError
from ur.config import RobotSettings
from ur.pose_sampler import PoseSampler

logger = logging.getLogger(__name__)
T = TypeVar("T")

RTDE_PORT, DASHBOARD_PORT = 30004, 29999
DISCONNECT_TIMEOUT_S = 1.0
# ur_rtde safety modes (getSafetyMode): stopped by safety, and the emergency stops
SAFETY_STOPS = {3: "protective stop", 5: "safeguard stop", 8: "safety violation", 9: "safety fault"}
SAFETY_EMERGENCY = {6: "system emergency stop", 7: "robot emergency stop"}
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
RTDE_REQUEST_PROTOCOL_VERSION = 86
POLL_S = 0.004
REACHED_M = 0.05 * MM
_abandoned: list[Any] = []  # interfaces done with, never to be destroyed


def _abandon(interface: Any) -> None:
    """Keep a ur_rtde interface alive for good once it is done with: its destructor joins its
    receive thread, which blocks on a dead connection or, once that thread has thrown, aborts the
    process ("terminate called without an active exception"); the CLI then exits without
    finalising (core.backend_worker.left_behind)."""
    import ctypes

    _abandoned.append(interface)
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(interface))
    leave_behind(interface)


def _retire(interface: Any, what: str, name: str) -> None:
    """Disconnect a ur_rtde interface, bounded (its disconnect can wait forever on a controller that
    stopped answering), then abandon it."""
    try:
        call_bounded(interface.disconnect, timeout_s=DISCONNECT_TIMEOUT_S, what=what)
    except (RuntimeError, TimeoutError) as exc:
        logger.warning("%s: %s: %s", name, what, exc)
    _abandon(interface)


def call_bounded(function: Callable[..., T], *args: Any, timeout_s: float, what: str) -> T:
    """Run a vendor call on a daemon thread and wait at most `timeout_s`; TimeoutError if it did not
    return (the thread is left behind, blocked in the vendor library)."""
    result: list[Any] = []
    error: list[BaseException] = []

    def run() -> None:
        try:
            result.append(function(*args))
        except BaseException as exc:  # re-raised in the caller's thread
            error.append(exc)

    thread = threading.Thread(target=run, name=f"ur-{what}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise TimeoutError(f"{what} did not return within {timeout_s:.1f} s")
    if error:
        raise error[0]
    return result[0]


@dataclass(frozen=True)
class ContactReading:
    """A guarded move that met a force: the TCP position (robot base frame, metres) and the force
    where it crossed the threshold, and where it came to rest."""

    crossed_at: tuple[float, float, float]
    crossed_force_n: float
    rest_at: tuple[float, float, float]
    rest_force_n: float


class ArmFault(BackendError):
    """The arm cannot go on (connection lost, protective or emergency stop, force limit)."""


class ArmFaultLatched(ArmFault, FaultLatched):
    """A command refused while the arm's fault is latched."""


class MotionStopped(BackendError):
    """The move was stopped on request (the leaf that started it was terminated)."""


@dataclass(frozen=True)
class Waypoint:
    """One move of a blended path, in the robot's frame: a line (m/s, m/s^2) or a joint move to a
    TCP pose (the leading joint's rad/s, rad/s^2), and how far before its target the next move takes
    over (0: it stops there)."""

    target: Pose
    joint: bool
    speed: float
    acceleration: float
    blend_m: float


def pose_to_vector(pose: Pose) -> list[float]:
    rotation_vector, _ = cv2.Rodrigues(np.asarray(pose.rotation, dtype=float))
    return [float(v) for v in pose.position] + [float(v) for v in rotation_vector.ravel()]


def vector_to_pose(vector: list[float]) -> Pose:
    rotation, _ = cv2.Rodrigues(np.asarray(vector[3:6], dtype=float).reshape(3, 1))
    return Pose(np.asarray(vector[:3], dtype=float), np.asarray(rotation, dtype=float))


def probe_controller(host: str, timeout_s: float) -> None:
    """Fail fast, naming the port and the reason, unless both the RTDE server and the dashboard answer."""
    where = f"UR controller {host}"
    port = RTDE_PORT
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout_s) as connection:
            connection.settimeout(timeout_s)
            connection.sendall(struct.pack(">HBH", 5, RTDE_REQUEST_PROTOCOL_VERSION, 2))
            header = connection.recv(3)
            if len(header) < 3 or header[2] != RTDE_REQUEST_PROTOCOL_VERSION:
                raise BackendError(f"{where}:{RTDE_PORT}: not an RTDE server (unexpected reply {header!r})")
        port = DASHBOARD_PORT
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as connection:
            connection.settimeout(timeout_s)
            greeting = connection.recv(256)
            if not greeting:
                raise BackendError(f"{where}:{DASHBOARD_PORT}: the dashboard server closed the connection")
    except ConnectionRefusedError:
        raise BackendError(f"{where}:{port}: connection refused; is the robot powered on and in remote control?") from None
    except TimeoutError:
        raise BackendError(
            f"{where}:{port} ({_PORT_NAMES[port]}): no answer within {timeout_s:.1f} s (robot.connect_timeout_s); check robot.host"
        ) from None
    except socket.gaierror as exc:
        raise BackendError(f"{where}: unknown host ({exc}); check robot.host") from None
    except OSError as exc:
        raise BackendError(f"{where}:{port}: cannot connect ({exc}); check robot.host and the network") from None


_PORT_NAMES = {RTDE_PORT: "RTDE", DASHBOARD_PORT: "dashboard"}


class URArm:
    def __init__(self, settings: RobotSettings, stop_event: Any = None) -> None:
        """`stop_event`: a threading.Event-like object shared with whoever may request a stop (a
        multiprocessing.Event when the arm lives in the driver process)."""
        self.settings = settings
        self._control: Any = None
        self._receive: Any = None
        self._stop_requested = stop_event if stop_event is not None else threading.Event()
        self._last_timestamp: tuple[float, float] | None = None
        self._sampler: PoseSampler | None = None
        self._moving_to: Pose | None = None
        self.fault: str | None = None
        self.fault_kind: str | None = None

    @property
    def name(self) -> str:
        return f"UR controller {self.settings.host}"

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        probe_controller(self.settings.host, self.settings.connect_timeout_s)
        try:
            import rtde_control
            import rtde_receive
        except ImportError:
            raise BackendError("the UR backend needs ur_rtde: pip install 'servocell[ur]'") from None
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(self.settings.host)
            self._control = rtde_control.RTDEControlInterface(self.settings.host)
        except RuntimeError as exc:
            self.disconnect()
            raise BackendError(f"{self.name}: ur_rtde could not connect ({exc})") from None
        self.fault = self.fault_kind = None
        self.check()
        self._sampler = PoseSampler(self._receive, vector_to_pose)
        self._sampler.start()

    def disconnect(self) -> None:
        """Always safe to call and bounded: ur_rtde's disconnect can wait forever on a controller
        that stopped answering (its receive thread keeps reconnecting), so each runs on a daemon
        thread for at most DISCONNECT_TIMEOUT_S; one that does not return is left behind (`_retire`)."""
        if self._sampler is not None:
            self._sampler.stop()
            self._sampler = None
        for interface in (self._control, self._receive):
            if interface is not None:
                _retire(interface, "disconnect", self.name)
        self._control = self._receive = None

    # -- state -----------------------------------------------------------------------------
    def _fail(self, message: str, stop: bool = True, kind: str = "fault") -> None:
        """Latch the fault (the first cause stays the fault) and raise; `stop`: send stopL first (never
        to a controller that went away: a command to a vanished controller blocks for minutes).
        `kind`: "protective" for a protective stop (the one fault recovered automatically)."""
        if self.fault is None:
            self.fault, self.fault_kind = f"{self.name}: {message}", kind
        if stop:
            self._try_stop()
        raise ArmFault(f"{self.name}: {message}")

    def _fail_stalled_or(self, message: str) -> None:
        """A command that failed on a controller that went away, or whose state stopped coming, is
        reported as that (the first cause), not as a refusal."""
        receive, control = self._receive, self._control
        try:
            connected = receive is not None and control is not None and receive.isConnected() and control.isConnected()
        except RuntimeError:
            connected = False
        if not connected:
            self._fail("connection lost", stop=False, kind="connection")
        if receive is not None and self._last_timestamp is not None:
            try:
                stamp = float(receive.getTimestamp())
            except RuntimeError:
                stamp = self._last_timestamp[0]
            # the controller's clock should have run on with ours; what it lags by came late or not at all
            lag = (time.monotonic() - self._last_timestamp[1]) - (stamp - self._last_timestamp[0])
            if lag > self.settings.stale_data_s:
                self._fail(f"no fresh robot state for {lag:.1f} s (connection lost?)", stop=False, kind="stall")
        self._fail(message)

    def recover_from_protective_stop(self) -> str:
        """Through the dashboard (port 29999): wait until the controller allows it (UR: 5 s after the
        stop), close the safety popup, unlock, and re-upload the control script, which the stop ended.
        Never for an emergency stop. Returns what was done; raises ArmFault when it cannot."""
        receive = self._receive
        if receive is None or self._control is None:
            raise ArmFault(f"{self.name}: not connected; cannot recover")
        import dashboard_client

        dashboard = dashboard_client.DashboardClient(self.settings.host)
        try:
            call_bounded(dashboard.connect, timeout_s=self.settings.connect_timeout_s, what="dashboard connect")
            deadline = time.monotonic() + self.settings.recovery_timeout_s
            attempts = 0
            while True:
                mode = int(receive.getSafetyMode())
                if mode in SAFETY_EMERGENCY or receive.isEmergencyStopped():
                    raise ArmFault(f"{self.name}: {SAFETY_EMERGENCY.get(mode, 'emergency stop')}: never recovered automatically")
                if mode == SAFETY_NORMAL and not receive.isProtectiveStopped():
                    break
                if time.monotonic() > deadline:
                    raise ArmFault(f"{self.name}: the protective stop could not be unlocked within "
                                   f"{self.settings.recovery_timeout_s:.0f} s (robot.recovery_timeout_s)")
                attempts += 1
                for request in (dashboard.closeSafetyPopup, dashboard.unlockProtectiveStop):
                    try:
                        call_bounded(request, timeout_s=self.settings.command_ack_timeout_s * 2, what=request.__name__)
                    except (RuntimeError, TimeoutError) as exc:
                        logger.info("%s: %s: %s", self.name, request.__name__, exc)
                time.sleep(0.25)
            call_bounded(dashboard.closeSafetyPopup, timeout_s=self.settings.command_ack_timeout_s * 2, what="closeSafetyPopup")
            self._rebuild_control()
        except (RuntimeError, TimeoutError, BackendError) as exc:
            raise ArmFault(f"{self.name}: recovery failed ({exc})") from None
        finally:
            _retire(dashboard, "dashboard disconnect", self.name)
        self.fault, self.fault_kind, self._last_timestamp = None, None, None
        self._stop_requested.clear()
        self.check()
        return f"protective stop unlocked after {attempts} request(s), control interface rebuilt"

    def _rebuild_control(self) -> None:
        """The stop ended the control script: a new control interface uploads and starts it again."""
        import rtde_control

        old, self._control = self._control, None
        if old is not None:
            _retire(old, "disconnect of the stopped control interface", self.name)
        probe_controller(self.settings.host, self.settings.connect_timeout_s)  # its constructor would hang on silence
        self._control = rtde_control.RTDEControlInterface(self.settings.host)

    def check(self) -> None:
        """Raise ArmFault unless no fault is latched, the robot is connected, its data is fresh and
        it may move."""
        if self.fault is not None:
            raise ArmFaultLatched(f"{self.fault} (latched: nothing moves until a recovery clears it)", self.fault)
        receive = self._receive
        if receive is None or self._control is None:
            raise ArmFault(f"{self.name}: not connected")
        if not receive.isConnected() or not self._control.isConnected():
            self._fail("connection lost", stop=False, kind="connection")
        stamp, now = float(receive.getTimestamp()), time.monotonic()
        if self._last_timestamp is None or stamp != self._last_timestamp[0]:
            self._last_timestamp = (stamp, now)
        elif now - self._last_timestamp[1] > self.settings.stale_data_s:
            self._fail(f"no fresh robot state for {now - self._last_timestamp[1]:.1f} s (connection lost?)", stop=False, kind="stall")
        mode = int(receive.getSafetyMode())
        if receive.isEmergencyStopped() or mode in SAFETY_EMERGENCY:
            self._fail(f"{SAFETY_EMERGENCY.get(mode, 'emergency stop')}; release it and restart the program on the teach pendant")
        if receive.isProtectiveStopped() or mode in SAFETY_STOPS:
            protective = mode == SAFETY_PROTECTIVE_STOP or mode not in SAFETY_STOPS  # else: safeguard stop, violation, fault
            self._fail(f"{SAFETY_STOPS.get(mode, 'protective stop')}; check the cell, then unlock it on the teach pendant",
                       kind="protective" if protective else "safety")

    def tcp_pose(self) -> Pose:
        self.check()
        return vector_to_pose(list(self._receive.getActualTCPPose()))

    def force(self) -> np.ndarray:
        return np.asarray(self._receive.getActualTCPForce()[:3], dtype=float)

    def zero_force_sensor(self) -> None:
        self.check()
        try:
            self._command(self._control.zeroFtSensor)
        except (RuntimeError, TimeoutError) as exc:
            self._fail_stalled_or(f"zeroing the force/torque sensor failed ({exc})")

    def _command(self, function: Callable[..., T], *args: Any) -> T:
        """A command to the controller, bounded: a controller that stopped answering blocks ur_rtde."""
        return call_bounded(function, *args, timeout_s=self.settings.command_ack_timeout_s, what=function.__name__)

    # -- motion ----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """From any thread: the running move stops at its next poll, and every later move is refused
        until `clear_stop()`."""
        self._stop_requested.set()

    def clear_stop(self) -> None:
        self._stop_requested.clear()

    def _try_stop(self) -> None:
        try:
            connected = self._receive is not None and self._receive.isConnected()
            if connected and self._control is not None and self._control.isConnected():
                self._command(self._control.stopL, self.settings.stop_acceleration_mm_s2 / 1000.0)
        except (RuntimeError, TimeoutError) as exc:
            logger.warning("%s: stopL: %s", self.name, exc)

    def move_linear(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        self._run_move(target, speed_m_s, acceleration_m_s2, contact_threshold_n=None)

    def move_joint(self, target: Pose, speed_rad_s: float, acceleration_rad_s2: float) -> None:
        """moveJ to a TCP pose (the controller's inverse kinematics, nearest the current joints); the
        speed and acceleration are the leading joint's."""
        self._send_move(target, speed_rad_s, acceleration_rad_s2, joint=True)
        self._await_move(target, None)

    def move_path(self, waypoints: list[Waypoint]) -> None:
        """The waypoints as one blended path (ur_rtde's movePath: the path goes into the control
        script, which is uploaded again, and runs as one asynchronous operation), until the last."""
        if self._stop_requested.is_set():
            raise MotionStopped(f"{self.name}: a stop was requested; no further move in this job")
        self.check()
        import rtde_control

        path = rtde_control.Path()
        for waypoint in waypoints:
            kind = rtde_control.PathEntry.MoveJ if waypoint.joint else rtde_control.PathEntry.MoveL
            parameters = [*pose_to_vector(waypoint.target), waypoint.speed, waypoint.acceleration, waypoint.blend_m]
            path.addEntry(rtde_control.PathEntry(kind, rtde_control.PathEntry.PositionTcpPose, parameters))
        try:
            accepted = self._command(self._control.movePath, path, True)
        except (RuntimeError, TimeoutError, ValueError) as exc:
            accepted, why = False, f" ({exc})"
        else:
            why = ""
        if not accepted:
            self._fail_stalled_or(f"the controller refused a path of {len(waypoints)} moves to "
                                  f"{np.round(waypoints[-1].target.position / MM, 3).tolist()} mm{why}")
        self._await_move(waypoints[-1].target, None)

    def guarded_move(
        self, target: Pose, speed_m_s: float, acceleration_m_s2: float, threshold_n: float, within_m: float = 0.0
    ) -> ContactReading | None:
        """Move until `target` (within `within_m` of it, still moving: the next move replaces this
        one) or until the force exceeds `threshold_n`; returns where and at what force it crossed and
        where it came to rest (None when the target was reached without contact)."""
        self._send_move(target, speed_m_s, acceleration_m_s2)
        crossing = self._await_move(target, threshold_n, within_m)
        if crossing is None:
            return None
        rest = self._read_position_and_force()
        if rest[1] > self.settings.max_force_n:
            self._fail(f"force {rest[1]:.1f} N above the limit robot.max_force_n = {self.settings.max_force_n} N")
        return ContactReading(crossing[0], crossing[1], rest[0], rest[1])

    def _read_position_and_force(self) -> tuple[tuple[float, float, float], float]:
        position = [float(v) for v in self._receive.getActualTCPPose()[:3]]
        return (position[0], position[1], position[2]), float(np.linalg.norm(self.force()))

    def start_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        """Command a move and return while the arm is on its way (continuous servoing); one
        commanded during another replaces it on the controller. `wait_for_motion()` waits for it."""
        self._send_move(target, speed_m_s, acceleration_m_s2)
        self._moving_to = target

    def wait_for_motion(self, within_m: float = 0.0) -> None:
        target = self._moving_to
        if target is None:
            return
        if within_m <= 0:
            self._moving_to = None
        self._await_move(target, None, within_m)

    def pose_at(self, host_monotonic_s: float) -> Pose:
        """The reported TCP pose at an instant of this host's monotonic clock (see ur/pose_sampler.py)."""
        if self._sampler is None:
            raise ArmFault(f"{self.name}: not connected")
        try:
            return self._sampler.pose_at(host_monotonic_s)
        except PoseStreamError as exc:
            raise ArmFault(f"{self.name}: {exc}") from None

    def clock_offset_s(self) -> float | None:
        """host monotonic = controller timestamp + this (None before the first state)."""
        return None if self._sampler is None else self._sampler.clock.offset_s

    def _send_move(self, target: Pose, speed: float, acceleration: float, joint: bool = False) -> None:
        if self._stop_requested.is_set():
            raise MotionStopped(f"{self.name}: a stop was requested; no further move in this job")
        self.check()
        try:
            command = self._control.moveJ_IK if joint else self._control.moveL
            accepted = self._command(command, pose_to_vector(target), speed, acceleration, True)
        except (RuntimeError, TimeoutError, ValueError) as exc:  # ValueError: ur_rtde's range checks
            accepted, why = False, f" ({exc})"
        else:
            why = ""
        if not accepted:
            self._fail_stalled_or(f"the controller refused a move to {np.round(target.position / MM, 3).tolist()} mm{why}")

    def _run_move(self, target: Pose, speed: float, acceleration: float, contact_threshold_n: float | None) -> None:
        self._send_move(target, speed, acceleration)
        self._await_move(target, contact_threshold_n)

    def _await_move(
        self, target: Pose, contact_threshold_n: float | None, within_m: float = 0.0
    ) -> tuple[tuple[float, float, float], float] | None:
        """Until the target (None), or until the force crossed `contact_threshold_n`: then the
        position and force read at the crossing, the arm stopped."""
        deadline = time.monotonic() + self.settings.command_timeout_s
        while True:
            time.sleep(POLL_S)
            self.check()
            force = float(np.linalg.norm(self.force()))
            if force > self.settings.max_force_n:
                self._fail(f"force {force:.1f} N above the limit robot.max_force_n = {self.settings.max_force_n} N")
            if contact_threshold_n is not None and force > contact_threshold_n:
                crossed = [float(v) for v in self._receive.getActualTCPPose()[:3]]
                self._try_stop()
                return (crossed[0], crossed[1], crossed[2]), force
            if self._stop_requested.is_set():
                self._try_stop()
                raise MotionStopped(f"{self.name}: move stopped on request")
            position = np.asarray(self._receive.getActualTCPPose()[:3], dtype=float)
            remaining = float(np.linalg.norm(position - target.position))
            if 0 < within_m and remaining <= within_m:
                return None
            if remaining < REACHED_M and not self._control.getAsyncOperationProgressEx().isAsyncOperationRunning():
                return None
            if time.monotonic() > deadline:
                self._fail(f"move did not finish within {self.settings.command_timeout_s:.0f} s (robot.command_timeout_s)")


def descent_target(start: Pose, direction: Vector, distance_m: float) -> Pose:
    axis = np.asarray(direction, dtype=float) / float(np.linalg.norm(direction))
    return start.with_position(start.position + axis * distance_m)
