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
from typing import Any

import cv2
import numpy as np

from core.errors import BackendError
from core.geometry import MM, Pose, Vector
from ur.config import RobotSettings

logger = logging.getLogger(__name__)

RTDE_PORT, DASHBOARD_PORT = 30004, 29999
RTDE_REQUEST_PROTOCOL_VERSION = 86
POLL_S = 0.004
REACHED_M = 0.05 * MM


class ArmFault(BackendError):
    """The arm cannot go on (connection lost, protective or emergency stop, force limit)."""


class MotionStopped(BackendError):
    """The move was stopped on request (the leaf that started it was terminated)."""


def pose_to_vector(pose: Pose) -> list[float]:
    rotation_vector, _ = cv2.Rodrigues(np.asarray(pose.rotation, dtype=float))
    return [float(v) for v in pose.position] + [float(v) for v in rotation_vector.ravel()]


def vector_to_pose(vector: list[float]) -> Pose:
    rotation, _ = cv2.Rodrigues(np.asarray(vector[3:6], dtype=float).reshape(3, 1))
    return Pose(np.asarray(vector[:3], dtype=float), np.asarray(rotation, dtype=float))


def probe_controller(host: str, timeout_s: float) -> None:
    """Fail fast, with the reason, unless both the RTDE server and the dashboard answer."""
    where = f"UR controller {host}"
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout_s) as connection:
            connection.settimeout(timeout_s)
            connection.sendall(struct.pack(">HBH", 5, RTDE_REQUEST_PROTOCOL_VERSION, 2))
            header = connection.recv(3)
            if len(header) < 3 or header[2] != RTDE_REQUEST_PROTOCOL_VERSION:
                raise BackendError(f"{where}:{RTDE_PORT}: not an RTDE server (unexpected reply {header!r})")
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as connection:
            connection.settimeout(timeout_s)
            greeting = connection.recv(256)
            if not greeting:
                raise BackendError(f"{where}:{DASHBOARD_PORT}: the dashboard server closed the connection")
    except ConnectionRefusedError:
        raise BackendError(f"{where}: connection refused; is the robot powered on and in remote control?") from None
    except TimeoutError:
        raise BackendError(f"{where}: no answer within {timeout_s:.1f} s (robot.connect_timeout_s); check robot.host") from None
    except socket.gaierror as exc:
        raise BackendError(f"{where}: unknown host ({exc}); check robot.host") from None
    except OSError as exc:
        raise BackendError(f"{where}: cannot connect ({exc}); check robot.host and the network") from None


class URArm:
    def __init__(self, settings: RobotSettings) -> None:
        self.settings = settings
        self._control: Any = None
        self._receive: Any = None
        self._stop_requested = threading.Event()
        self._last_timestamp: tuple[float, float] | None = None
        self.fault: str | None = None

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
        self.fault = None
        self.check()

    def disconnect(self) -> None:
        """Always safe to call: a vanished controller must be disconnected before its objects go."""
        for interface in (self._control, self._receive):
            if interface is None:
                continue
            try:
                interface.disconnect()
            except RuntimeError as exc:
                logger.warning("%s: disconnect: %s", self.name, exc)
        self._control = self._receive = None

    # -- state -----------------------------------------------------------------------------
    def _fail(self, message: str, stop: bool = True) -> None:
        """Record the fault and raise; `stop`: send stopL first (never to a controller that went away:
        a command to a vanished controller blocks for minutes)."""
        self.fault = f"{self.name}: {message}"
        if stop:
            self._try_stop()
        raise ArmFault(self.fault)

    def check(self) -> None:
        """Raise ArmFault unless the robot is connected, its data is fresh and it may move."""
        receive = self._receive
        if receive is None or self._control is None:
            raise ArmFault(f"{self.name}: not connected")
        if not receive.isConnected() or not self._control.isConnected():
            self._fail("connection lost", stop=False)
        stamp, now = float(receive.getTimestamp()), time.monotonic()
        if self._last_timestamp is None or stamp != self._last_timestamp[0]:
            self._last_timestamp = (stamp, now)
        elif now - self._last_timestamp[1] > self.settings.stale_data_s:
            self._fail(f"no fresh robot state for {now - self._last_timestamp[1]:.1f} s (connection lost?)", stop=False)
        if receive.isEmergencyStopped():
            self._fail("emergency stop; release it and restart the program on the teach pendant")
        if receive.isProtectiveStopped():
            self._fail("protective stop; check the cell, then unlock it on the teach pendant")

    def tcp_pose(self) -> Pose:
        self.check()
        return vector_to_pose(list(self._receive.getActualTCPPose()))

    def force(self) -> np.ndarray:
        return np.asarray(self._receive.getActualTCPForce()[:3], dtype=float)

    def zero_force_sensor(self) -> None:
        self.check()
        self._control.zeroFtSensor()

    # -- motion ----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """From any thread: the running move stops at its next poll."""
        self._stop_requested.set()

    def _try_stop(self) -> None:
        try:
            connected = self._receive is not None and self._receive.isConnected()
            if connected and self._control is not None and self._control.isConnected():
                self._control.stopL(2.0)
        except RuntimeError as exc:
            logger.warning("%s: stopL: %s", self.name, exc)

    def move_linear(self, target: Pose, speed_m_s: float, acceleration_m_s2: float) -> None:
        self._run_move(target, speed_m_s, acceleration_m_s2, contact_threshold_n=None)

    def guarded_move(self, target: Pose, speed_m_s: float, acceleration_m_s2: float, threshold_n: float) -> float | None:
        """Move until `target` or until the force exceeds `threshold_n`; returns the contact force
        (None when the target was reached without contact)."""
        return self._run_move(target, speed_m_s, acceleration_m_s2, contact_threshold_n=threshold_n)

    def _run_move(self, target: Pose, speed: float, acceleration: float, contact_threshold_n: float | None) -> float | None:
        self._stop_requested.clear()
        self.check()
        if not self._control.moveL(pose_to_vector(target), speed, acceleration, True):
            self._fail(f"the controller refused a move to {np.round(target.position / MM, 3).tolist()} mm")
        deadline = time.monotonic() + self.settings.command_timeout_s
        while True:
            time.sleep(POLL_S)
            self.check()
            force = float(np.linalg.norm(self.force()))
            if force > self.settings.max_force_n:
                self._fail(f"force {force:.1f} N above the limit robot.max_force_n = {self.settings.max_force_n} N")
            if contact_threshold_n is not None and force > contact_threshold_n:
                self._try_stop()
                return force
            if self._stop_requested.is_set():
                self._try_stop()
                raise MotionStopped(f"{self.name}: move stopped on request")
            position = np.asarray(self._receive.getActualTCPPose()[:3], dtype=float)
            arrived = float(np.linalg.norm(position - target.position)) < REACHED_M
            if arrived and not self._control.getAsyncOperationProgressEx().isAsyncOperationRunning():
                return None
            if time.monotonic() > deadline:
                self._fail(f"move did not finish within {self.settings.command_timeout_s:.0f} s (robot.command_timeout_s)")


def descent_target(start: Pose, direction: Vector, distance_m: float) -> Pose:
    axis = np.asarray(direction, dtype=float) / float(np.linalg.norm(direction))
    return start.with_position(start.position + axis * distance_m)
