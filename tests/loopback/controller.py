"""The simulated arm: motion against the board, the safety system and the RTDE state snapshot.

``Controller`` also carries the emulated control script (``ControlScriptMixin``) and the gripper (``GripperMixin``).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from typing import Any

from tests.loopback.constants import (
    HOME_Q,
    JOINT_MODE_POWER_OFF,
    JOINT_MODE_RUNNING,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
    STATUS_BIT_EMERGENCY,
    STATUS_BIT_NORMAL,
    STATUS_BIT_PROTECTIVE,
    STATUS_BIT_ROBOT_EMERGENCY,
    STATUS_BIT_STOPPED_BY_SAFETY,
)
from tests.loopback.control_script import ControlScriptMixin
from tests.loopback.gripper import Gripper, GripperMixin
from tests.loopback.motion import Circle, Motion, PathWaypoint, WorldConfig, distance

logger = logging.getLogger(__name__)


class Controller(ControlScriptMixin, GripperMixin):
    """The simulated arm, its safety system, the emulated ur_rtde control script and the gripper."""

    def __init__(self, world: WorldConfig, die_after_moves: int | None = None) -> None:
        self.world = world
        self.die_after_moves = die_after_moves
        self.lock = threading.RLock()
        self._t_start = time.monotonic()
        self.commanded = list(world.initial_tcp)
        self.actual = list(world.initial_tcp)
        self.velocity = [0.0] * 6
        self.raw_force = [0.0] * 6
        self.ft_offset = [0.0] * 6
        self.motion: Motion | None = None
        self.move_count = 0
        self.safety_mode = SAFETY_NORMAL
        self.robot_mode = ROBOT_MODE_RUNNING
        self.protective_stop_at = 0.0
        self.program_running = False
        self.script_executing = False
        self.done_when_still = False
        self.inputs: dict[str, Any] = {}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.async_wr_count = 0
        self.async_op_id = 0
        self.gripper = Gripper()
        self._gripper_t = 0.0
        self._gripper_history: deque[tuple[float, dict[str, int]]] = deque()
        self.custom_program_until: float | None = None
        self.path: list[PathWaypoint] = []  # the moves the last control script uploaded carries (movePath)
        self.snapshot: dict[str, Any] = {}
        self._refresh_snapshot(self.now())

    # ----------------------------------------------------------------------------------------------------------- time

    @property
    def clock_origin_s(self) -> float:
        """The host monotonic instant this controller's clock counts from."""
        return self._t_start

    def now(self) -> float:
        """Simulated seconds since the controller started (real time multiplied by ``time_scale``)."""
        return (time.monotonic() - self._t_start) * self.world.time_scale

    # -------------------------------------------------------------------------------------------------------- physics

    def tick(self) -> None:
        with self.lock:
            t = self.now()
            self._advance_motion(t)
            self._check_safety(t)
            self._step_script(t)
            self._step_gripper(t)
            self._refresh_snapshot(t)

    def _advance_motion(self, t: float) -> None:
        if self.motion is not None:
            self.commanded = self.motion.pose(t)
            self.velocity = self.motion.velocity(t)
            self._maybe_die(t)
            self._maybe_stop(t)
        else:
            self.velocity = [0.0] * 6
        self.actual, self.raw_force = self._contact(self.commanded, self.actual)
        motion = self.motion
        if motion is not None and motion.finished(t):
            if motion.is_stop or distance(self.actual, motion.target) < 1e-7:
                self._finish_motion()

    def _maybe_die(self, t: float) -> None:
        motion = self.motion
        if motion is None or motion.is_stop or self.die_after_moves is None:
            return
        # The first move from the configured one on that gets halfway: a move stopped early by contact does not
        # get there, and the next one must still kill the controller.
        if motion.move_number >= self.die_after_moves and t - motion.t0 >= motion.duration / 2:
            logger.warning("dying halfway through move %d as configured", motion.move_number)
            logging.shutdown()
            os._exit(17)

    def _maybe_stop(self, t: float) -> None:
        motion = self.motion
        if motion is None or motion.is_stop or self.world.protective_stop_in_move != motion.move_number:
            return
        if t - motion.t0 >= motion.duration / 2 and self.safety_mode == SAFETY_NORMAL:
            logger.warning("protective stop halfway through move %d as configured", motion.move_number)
            self.protective_stop()

    def _contact(self, cmd: list[float], prev: list[float]) -> tuple[list[float], list[float]]:
        """Where the TCP really is for a commanded pose, and the force the world puts on it."""
        board_z = self.world.board_z
        force = [0.0] * 6
        if cmd[2] >= board_z:
            return list(cmd), force
        actual = list(cmd)
        if prev[2] < board_z - 1e-9:
            hole = self._hole_at(prev[0], prev[1])
            if hole is not None:
                self._clamp_to_hole(actual, force, hole)
                return actual, force
        if self._hole_at(cmd[0], cmd[1]) is not None:
            return actual, force
        # A stubbed lead: the arm holds its commanded pose (position control) and the stack of
        # leads, part, fingers and board takes the difference.
        force[2] = self.world.stiffness_n_per_m * (board_z - cmd[2])
        return actual, force

    def _hole_at(self, x: float, y: float) -> Circle | None:
        return next((h for h in self.world.holes if h.contains(x, y, 1e-7)), None)

    def _clamp_to_hole(self, actual: list[float], force: list[float], hole: Circle) -> None:
        dx, dy = actual[0] - hole.x, actual[1] - hole.y
        off = math.hypot(dx, dy)
        if off <= hole.radius:
            return
        excess = off - hole.radius
        actual[0] = hole.x + dx / off * hole.radius
        actual[1] = hole.y + dy / off * hole.radius
        force[0] = -self.world.stiffness_n_per_m * excess * dx / off
        force[1] = -self.world.stiffness_n_per_m * excess * dy / off

    def _finish_motion(self) -> None:
        motion = self.motion
        if motion is None:
            return
        self.commanded = list(motion.target)
        self.motion = None
        self.velocity = [0.0] * 6
        if motion.is_async:
            self._write_async_progress(-1)
        if self.done_when_still:
            self._signal_done()

    def _check_safety(self, t: float) -> None:
        if self.safety_mode != SAFETY_NORMAL:
            return
        if math.hypot(*self.raw_force[:3]) > self.world.protective_stop_force_n:
            logger.info(
                "force %.1f N above %.1f N: protective stop",
                math.hypot(*self.raw_force[:3]),
                self.world.protective_stop_force_n,
            )
            self.protective_stop()

    # --------------------------------------------------------------------------------------------------------- safety

    def _halt(self) -> None:
        """Stop dead where the TCP is (it relaxes: the commanded pose becomes the actual one) and end the program."""
        if self.motion is not None and self.motion.is_async:
            self._write_async_progress(-1)
        self.motion = None
        self.commanded = list(self.actual)
        self.velocity = [0.0] * 6
        self.actual, self.raw_force = self._contact(self.commanded, self.actual)
        self.done_when_still = False
        self._stop_program("safety stop")

    def protective_stop(self) -> None:
        with self.lock:
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                return
            logger.info("protective stop")
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.protective_stop_at = self.now()
            self._halt()

    def emergency_stop(self) -> None:
        with self.lock:
            logger.info("emergency stop")
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.robot_mode = ROBOT_MODE_POWER_OFF
            self._halt()

    def unlock_protective_stop(self) -> str:
        with self.lock:
            if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                return "Protective stop releasing"
            if self.now() - self.protective_stop_at < self.world.unlock_delay_s:
                return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking"
            self.safety_mode = SAFETY_NORMAL
            logger.info("protective stop unlocked")
            return "Protective stop releasing"

    def restart_safety(self) -> None:
        with self.lock:
            self.safety_mode = SAFETY_NORMAL
            if self.robot_mode == ROBOT_MODE_RUNNING:
                self.robot_mode = ROBOT_MODE_POWER_OFF

    def safety_status_bits(self) -> int:
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            return STATUS_BIT_PROTECTIVE | STATUS_BIT_STOPPED_BY_SAFETY
        if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
            return STATUS_BIT_ROBOT_EMERGENCY | STATUS_BIT_EMERGENCY | STATUS_BIT_STOPPED_BY_SAFETY
        return STATUS_BIT_NORMAL

    def can_move(self) -> bool:
        return self.safety_mode == SAFETY_NORMAL and self.robot_mode == ROBOT_MODE_RUNNING

    # ------------------------------------------------------------------------------------------------------- snapshot

    def _refresh_snapshot(self, t: float) -> None:
        powered = self.robot_mode == ROBOT_MODE_RUNNING
        force = [r - o for r, o in zip(self.raw_force, self.ft_offset, strict=True)]
        values: dict[str, Any] = {
            "timestamp": t,
            "actual_TCP_pose": list(self.actual),
            "target_TCP_pose": list(self.commanded),
            "actual_TCP_speed": list(self.velocity),
            "target_TCP_speed": list(self.velocity),
            "actual_TCP_force": force,
            "ft_raw_wrench": list(self.raw_force),
            "target_q": HOME_Q,
            "actual_q": HOME_Q,
            "joint_mode": [JOINT_MODE_RUNNING if powered else JOINT_MODE_POWER_OFF] * 6,
            "joint_temperatures": [30.0] * 6,
            "robot_mode": self.robot_mode,
            "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode,
            "safety_status_bits": self.safety_status_bits(),
            "robot_status_bits": (1 if powered else 0) | (2 if self.program_running else 0),
            "runtime_state": RUNTIME_PLAYING if self.program_running else RUNTIME_STOPPED,
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0 if powered else 0.0,
            "actual_execution_time": 0.1,
            "actual_tool_accelerometer": [0.0, 0.0, 9.81],
        }
        for i in range(48):
            values[f"output_int_register_{i}"] = self.out_int[i]
            values[f"output_double_register_{i}"] = self.out_double[i]
        self.snapshot = values
