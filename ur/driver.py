"""The robot driver in a supervised child process. ur_rtde lives there, so that what it cannot
survive becomes a clean, latched fault of the cell instead of a dead or hung one: a malformed
packet aborts the process that holds it (std::length_error in its receive thread), and a
controller that answers the connection probe and then goes silent blocks its constructors while
they hold the GIL. The parent waits for every reply with a timeout and watches the child; a stop
request crosses over a shared event, so it reaches a move in progress at its next poll."""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
from multiprocessing.connection import Connection
from typing import Any

from core.errors import BackendError
from core.geometry import Pose
from core.process import die_with_parent
from ur.arm import ArmFault, ContactReading, MotionStopped, URArm, Waypoint
from ur.config import RobotSettings

logger = logging.getLogger(__name__)

REPLY_MARGIN_S = 5.0  # on top of the call's own bound (a move's command_timeout_s, ...)
ERRORS: dict[str, type[BackendError]] = {"ArmFault": ArmFault, "MotionStopped": MotionStopped, "BackendError": BackendError}


def _serve(settings: dict[str, Any], conn: Connection, stop: Any, parent_pid: int) -> None:
    """The child: one URArm, one request at a time; never runs ur_rtde's destructors."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C means
    arm = URArm(RobotSettings(**settings), stop_event=stop)

    def parent_gone(_signum: int, _frame: Any) -> None:
        stop.set()
        arm._try_stop()  # the arm must not go on without the cell that commanded it
        os._exit(1)

    signal.signal(signal.SIGTERM, parent_gone)
    if not die_with_parent(parent_pid):
        os._exit(1)
    while True:
        try:
            method, args = conn.recv()
        except (EOFError, OSError):
            parent_gone(0, None)
        try:
            reply = ("ok", getattr(arm, method)(*args), arm.fault, arm.fault_kind)
        except BackendError as exc:
            reply = ("error", (type(exc).__name__ if type(exc).__name__ in ERRORS else "BackendError", str(exc)), arm.fault, arm.fault_kind)
        conn.send(reply)
        if method == "disconnect":
            os._exit(0)


class ArmProcess:
    """URArm's interface, served by a child process. No process before connect()."""

    def __init__(self, settings: RobotSettings) -> None:
        self.settings = settings
        self.fault: str | None = None
        self.fault_kind: str | None = None
        self._process: Any = None
        self._conn: Connection | None = None
        self._stop: Any = None

    @property
    def name(self) -> str:
        return f"UR controller {self.settings.host}"

    # -- the child ---------------------------------------------------------------------------
    def connect(self) -> None:
        context = multiprocessing.get_context("spawn")  # never fork a process with threads
        self._stop = context.Event()
        parent, child = context.Pipe()
        self._process = context.Process(
            target=_serve, args=(self.settings.model_dump(), child, self._stop, os.getpid()), name="ur-driver", daemon=True
        )
        self._process.start()
        child.close()
        self._conn = parent
        self.fault = self.fault_kind = None
        # the probe of both ports, then both constructors
        self._call("connect", timeout_s=3 * self.settings.connect_timeout_s, margin_s=2.0, silent=(
            f"ur_rtde did not connect within {3 * self.settings.connect_timeout_s + 2:.0f} s: the controller answered "
            "the connection probe, then went silent (3 x robot.connect_timeout_s, plus 2 s)"))

    def disconnect(self) -> None:
        process, conn = self._process, self._conn
        if process is None:
            return
        try:
            if conn is not None and process.is_alive():
                conn.send(("disconnect", ()))
                conn.poll(3.0)
        except (OSError, EOFError) as exc:
            logger.info("%s: driver disconnect: %s", self.name, exc)
        process.join(1.0)
        if process.is_alive():
            process.kill()
            process.join(2.0)
        self._process = self._conn = None

    def _latch(self, message: str, kind: str = "fault") -> ArmFault:
        if self.fault is None:
            self.fault, self.fault_kind = f"{self.name}: {message}", kind
        return ArmFault(f"{self.name}: {message}")

    def _call(self, method: str, *args: Any, timeout_s: float, silent: str | None = None, margin_s: float = REPLY_MARGIN_S) -> Any:
        if self.fault is not None and method not in ("recover_from_protective_stop",):
            raise ArmFault(f"{self.fault} (latched: nothing moves until a recovery clears it)")
        process, conn = self._process, self._conn
        if process is None or conn is None:
            raise ArmFault(f"{self.name}: not connected")
        try:
            conn.send((method, args))
        except OSError as exc:
            raise self._latch(f"the robot driver process is gone ({exc})", kind="driver") from None
        deadline = time.monotonic() + timeout_s + margin_s
        while not conn.poll(0.02):
            if not process.is_alive():
                raise self._latch(f"the robot driver process died ({_exit_status(process.exitcode)}); "
                                  "ur_rtde crashed (a malformed packet from the controller?)", kind="driver")
            if time.monotonic() > deadline:
                process.kill()
                raise self._latch(silent or f"the robot driver did not answer '{method}' within "
                                  f"{timeout_s + margin_s:.0f} s (the controller stopped answering?)", kind="stall")
        try:
            status, value, fault, kind = conn.recv()
        except (EOFError, OSError):
            process.join(1.0)
            raise self._latch(f"the robot driver process died ({_exit_status(process.exitcode)})", kind="driver") from None
        if fault is not None and self.fault is None:
            self.fault, self.fault_kind = fault, kind
        elif fault is None and method == "recover_from_protective_stop" and status == "ok":
            self.fault = self.fault_kind = None
        if status == "ok":
            return value
        error_type, message = value
        raise ERRORS[error_type](message)

    # -- the arm -----------------------------------------------------------------------------
    def check(self) -> None:
        self._call("check", timeout_s=1.0)

    def tcp_pose(self) -> Pose:
        pose: Pose = self._call("tcp_pose", timeout_s=1.0)
        return pose

    def zero_force_sensor(self) -> None:
        self._call("zero_force_sensor", timeout_s=self.settings.command_ack_timeout_s)

    def request_stop(self) -> None:
        """From any thread: the move in progress (in the child) stops at its next poll."""
        if self._stop is not None:
            self._stop.set()

    def clear_stop(self) -> None:
        if self._stop is not None:
            self._stop.clear()

    def move_linear(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        self._call("move_linear", target, speed_m_s, acceleration_m_s2, timeout_s=self.settings.command_timeout_s)

    def move_joint(self, target: Pose, speed_rad_s: float, acceleration_rad_s2: float) -> None:
        self._call("move_joint", target, speed_rad_s, acceleration_rad_s2, timeout_s=self.settings.command_timeout_s)

    def move_path(self, waypoints: list[Waypoint]) -> None:
        self._call("move_path", waypoints, timeout_s=self.settings.command_timeout_s + self.settings.command_ack_timeout_s)

    def guarded_move(
        self, target: Pose, speed_m_s: float, acceleration_m_s2: float, threshold_n: float, within_m: float = 0.0
    ) -> ContactReading | None:
        contact: ContactReading | None = self._call("guarded_move", target, speed_m_s, acceleration_m_s2, threshold_n, within_m,
                                                    timeout_s=self.settings.command_timeout_s)
        return contact

    def start_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        self._call("start_move", target, speed_m_s, acceleration_m_s2, timeout_s=self.settings.command_ack_timeout_s)

    def wait_for_motion(self, within_m: float = 0.0) -> None:
        self._call("wait_for_motion", within_m, timeout_s=self.settings.command_timeout_s)

    def pose_at(self, host_monotonic_s: float) -> Pose:
        """The child stamps on the same clock: CLOCK_MONOTONIC is the host's, not the process's."""
        pose: Pose = self._call("pose_at", host_monotonic_s, timeout_s=1.0)
        return pose

    def clock_offset_s(self) -> float | None:
        offset: float | None = self._call("clock_offset_s", timeout_s=1.0)
        return offset

    def recover_from_protective_stop(self) -> str:
        done: str = self._call("recover_from_protective_stop",
                               timeout_s=self.settings.recovery_timeout_s + 3 * self.settings.connect_timeout_s)
        return done


def _exit_status(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"
