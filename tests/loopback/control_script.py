"""The emulated ur_rtde control script: the register protocol of the program ur_rtde uploads to port 30003."""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from tests.loopback.constants import (
    CMD_MOVE_PATH,
    CMD_MOVEJ_IK,
    CMD_MOVEL,
    CMD_NONE,
    CMD_PROTECTIVE_STOP,
    CMD_STOP_SCRIPT,
    CMD_STOPJ,
    CMD_STOPL,
    CMD_ZERO_FT,
    CONTROL_SCRIPT_MARKER,
    REALTIME_CMDS,
    SCRIPT_DONE,
    SCRIPT_READY,
)
from tests.loopback.motion import JointMotion, Motion, PathMotion, PathWaypoint, WorldConfig

logger = logging.getLogger(__name__)
NUMBER = r"[-+0-9.eE]+"
# A path's line as ur_rtde's PathEntry writes it into the control script: movel(p[x,y,z,rx,ry,rz],a=..,v=..,r=..)
PATH_LINE = re.compile(rf"^\s*(movel|movej)\(p\[({NUMBER}(?:,{NUMBER}){{5}})\],a=({NUMBER}),v=({NUMBER}),r=({NUMBER})\)\s*$")


def injected_path(script: str) -> list[PathWaypoint]:
    """The moves ur_rtde injected into the control script's exec_move_path(), in order."""
    waypoints = []
    for line in script.splitlines():
        match = PATH_LINE.match(line)
        if match is not None:
            kind, pose, accel, speed, blend = match.groups()
            waypoints.append(PathWaypoint(kind == "movej", [float(v) for v in pose.split(",")], float(speed), float(accel), float(blend)))
    return waypoints


class ControlScriptMixin:
    """The program part of ``Controller``: scripts from the script port, and the control script's main loop."""

    # Provided by Controller.
    lock: threading.RLock
    world: WorldConfig
    commanded: list[float]
    raw_force: list[float]
    ft_offset: list[float]
    motion: Motion | None
    move_count: int
    safety_mode: int
    robot_mode: int
    program_running: bool
    script_executing: bool
    done_when_still: bool
    inputs: dict[str, Any]
    out_int: list[int]
    async_wr_count: int
    async_op_id: int
    custom_program_until: float | None
    path: list[PathWaypoint]

    if TYPE_CHECKING:

        def now(self) -> float: ...

        def can_move(self) -> bool: ...

        def protective_stop(self) -> None: ...

        def _refresh_snapshot(self, t: float) -> None: ...

    def load_script(self, script: str) -> None:
        """A program arrived on the script port: the ur_rtde control script is emulated, others end at once."""
        with self.lock:
            if not self.can_move():
                logger.warning("program refused: safety mode %d, robot mode %d", self.safety_mode, self.robot_mode)
                return
            if self.program_running:
                self._stop_program("replaced by a new program")
            if CONTROL_SCRIPT_MARKER in script:
                self.path = injected_path(script)
                self._start_control_script()
            else:
                logger.info("custom program received (%d bytes): reported as run and done", len(script))
                self.program_running = True
                self.out_int[0] = SCRIPT_DONE
                self.custom_program_until = self.now() + 0.05 * self.world.time_scale

    def _start_control_script(self) -> None:
        logger.info("control script started")
        self.program_running = True
        self.script_executing = False
        self.done_when_still = False
        self.custom_program_until = None
        self.out_int[0] = 0
        self._write_async_progress(-1)

    def _stop_program(self, reason: str) -> None:
        if self.program_running:
            logger.info("program stopped: %s", reason)
        if self.motion is not None and not self.motion.is_stop:
            self.motion = self.motion.braking(self.now(), 10.0) if self.can_move() else None
        self.program_running = False
        self.script_executing = False
        self.done_when_still = False
        self.custom_program_until = None

    def stop_program(self) -> None:
        with self.lock:
            self._stop_program("stopped from the dashboard")

    def set_inputs(self, values: dict[str, Any]) -> None:
        with self.lock:
            self.inputs.update(values)
            t = self.now()
            self._step_script(t)
            self._refresh_snapshot(t)

    def _in_int(self, index: int) -> int:
        return int(self.inputs.get(f"input_int_register_{index}", 0))

    def _in_double(self, index: int) -> float:
        return float(self.inputs.get(f"input_double_register_{index}", 0.0))

    def _step_script(self, t: float) -> None:
        """One pass of the control script's main loop: read the command register, answer in the state register."""
        if self.custom_program_until is not None and t >= self.custom_program_until:
            self.program_running = False
            self.custom_program_until = None
        if not self.program_running or self.custom_program_until is not None:
            return
        cmd = self._in_int(0)
        if cmd == CMD_NONE:
            if not self.done_when_still:
                self.script_executing = False
                self.out_int[0] = SCRIPT_READY
            return
        if cmd in REALTIME_CMDS:
            self.out_int[0] = SCRIPT_READY
            return
        if self.script_executing:
            return
        self.script_executing = True
        self.out_int[0] = 0
        self._process_cmd(cmd, t)

    def _signal_done(self) -> None:
        self.done_when_still = False
        self.out_int[0] = SCRIPT_DONE

    def _process_cmd(self, cmd: int, t: float) -> None:
        handlers: dict[int, Callable[[float], None]] = {
            CMD_MOVEL: self._cmd_movel,
            CMD_MOVEJ_IK: self._cmd_movej_ik,
            CMD_MOVE_PATH: self._cmd_move_path,
            CMD_STOPL: self._cmd_stop,
            CMD_STOPJ: self._cmd_stop,
            CMD_ZERO_FT: self._cmd_zero_ft,
            CMD_PROTECTIVE_STOP: lambda _t: self.protective_stop(),
            CMD_STOP_SCRIPT: lambda _t: self._stop_program("stop script command"),
        }
        handler = handlers.get(cmd)
        if handler is None:
            logger.warning("control script command %d is not emulated: reported done", cmd)
            self._signal_done()
            return
        handler(t)

    def _cmd_movel(self, t: float) -> None:
        self._start_move(t, "moveL", lambda target, speed, accel: Motion.linear(self.commanded, target, speed, accel, t))

    def _cmd_movej_ik(self, t: float) -> None:
        self._start_move(t, "moveJ_IK", lambda target, speed, accel: JointMotion.between(
            self.commanded, target, speed, accel, t, self.world.tool_length_m))

    def _cmd_move_path(self, t: float) -> None:
        """The path the last uploaded control script carries, as one move."""
        if not self.path:
            logger.warning("move_path without a path in the control script: reported done")
            self._signal_done()
            return
        is_async = self._in_int(1) == 1
        self.move_count += 1
        logger.info("move %d: movePath of %d (%s) to %s, blends %s mm async=%s", self.move_count, len(self.path),
                    " ".join("movej" if w.joint else "movel" for w in self.path), _fmt(self.path[-1].target),
                    [round(w.blend_m * 1000, 2) for w in self.path], is_async)
        self._begin(PathMotion.through(self.commanded, self.path, t, self.world.tool_length_m), is_async)

    def _start_move(self, t: float, kind: str, plan: Callable[[list[float], float, float], Motion]) -> None:
        """A move command's registers (pose, speed, acceleration, async), the motion `plan` makes of them."""
        target = [self._in_double(i) for i in range(6)]
        speed, accel, is_async = self._in_double(6), self._in_double(7), self._in_int(1) == 1
        self.move_count += 1
        logger.info("move %d: %s to %s v=%.4g a=%.4g async=%s", self.move_count, kind, _fmt(target), speed, accel, is_async)
        self._begin(plan(target, speed, accel), is_async)

    def _begin(self, motion: Motion, is_async: bool) -> None:
        if self.motion is not None and self.motion.is_async:
            self._write_async_progress(-1)
        motion.move_number, motion.is_async = self.move_count, is_async
        self.motion = motion
        if is_async:
            self._write_async_progress(0)
            self._signal_done()
        else:
            self.done_when_still = True

    def _cmd_stop(self, t: float) -> None:
        decel, is_async = self._in_double(0), self._in_int(1) == 1
        logger.info("stop a=%.4g async=%s", decel, is_async)
        if self.motion is None:
            self._signal_done()
            return
        if self.motion.is_async:
            self._write_async_progress(-1)
        self.motion = self.motion.braking(t, decel)
        if is_async:
            self.motion.is_async = True
            self._write_async_progress(0)
            self._signal_done()
        else:
            self.done_when_still = True

    def _cmd_zero_ft(self, _t: float) -> None:
        self.ft_offset = list(self.raw_force)
        logger.info("force/torque sensor zeroed at %s", _fmt(self.ft_offset))
        self._signal_done()

    def _write_async_progress(self, value: int) -> None:
        """The control script's async status word: op id bits 24-30, write count 16-23, running bit 15, progress."""
        self.async_wr_count = (self.async_wr_count + 1) % 128
        if value == 0:
            self.async_op_id = (self.async_op_id + 1) % 128
        word = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            word += value + 32768
        self.out_int[2] = word


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.5f}" for v in values) + "]"
