"""A loopback Universal Robots controller that the real ur_rtde 1.6.5 client can drive.

It serves, on one bind address: RTDE (30004), the dashboard server (29999), the script port (30003, where ur_rtde
uploads its control script, whose register protocol is emulated here) and the Robotiq URCap gripper socket (63352).
A deterministic world (straight-line moves, a board with holes, parts at feeders) stands in for the arm.

Run: ``python -m tests.loopback.ur_controller --host 127.0.0.2 --world world.json [--die-after-moves N] [--log F]``.
It prints ``ready`` once every port listens; SIGUSR1 is a protective stop, SIGUSR2 an emergency stop, SIGTERM exits.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from tests.loopback import rtde_protocol as rp

logger = logging.getLogger(__name__)

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
GRIPPER_PORT = 63352

CONTROLLER_VERSION = (5, 11, 1, 108318)
POLYSCOPE_VERSION = "URSoftware 5.11.1.108318 (Dec 06 2021)"
SERIAL_NUMBER = "20235500001"
TICK_S = 0.002
CONTROL_SCRIPT_MARKER = "def rtde_control():"
HOME_Q = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

# Safety modes and status bits as the RTDE guide and ur_rtde number them.
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_ROBOT_EMERGENCY_STOP = 7
STATUS_BIT_NORMAL = 1 << 0
STATUS_BIT_PROTECTIVE = 1 << 2
STATUS_BIT_ROBOT_EMERGENCY = 1 << 6
STATUS_BIT_EMERGENCY = 1 << 7
STATUS_BIT_STOPPED_BY_SAFETY = 1 << 10
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
JOINT_MODE_RUNNING = 253
JOINT_MODE_POWER_OFF = 239

# Commands of the ur_rtde control script (input_int_register_0).
CMD_NONE = 0
CMD_MOVEJ_IK = 2
CMD_MOVEL = 3
CMD_ZERO_FT = 8
CMD_PROTECTIVE_STOP = 31
CMD_STOPL = 33
CMD_STOPJ = 34
CMD_STOP_SCRIPT = 255
REALTIME_CMDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
SCRIPT_READY = 1
SCRIPT_DONE = 2


# --------------------------------------------------------------------------------------------------------------- world


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    radius: float
    z: float = 0.0

    def contains(self, x: float, y: float, margin: float = 1e-9) -> bool:
        return math.hypot(x - self.x, y - self.y) <= self.radius + margin


@dataclass(frozen=True)
class WorldConfig:
    """The simulated cell, from the ``--world`` JSON file (metres, radians, seconds)."""

    initial_tcp: list[float]
    board_z: float = 0.0
    holes: list[Circle] = field(default_factory=list)
    feeders: list[Circle] = field(default_factory=list)
    stiffness_n_per_m: float = 20000.0
    protective_stop_force_n: float = 150.0
    time_scale: float = 1.0
    unlock_delay_s: float = 0.0
    feeder_z_tolerance: float = 0.002
    part_contact_pos: int = 227
    max_output_hz: float = 500.0

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldConfig:
        scalars = {
            "board_z": float,
            "stiffness_n_per_m": float,
            "protective_stop_force_n": float,
            "time_scale": float,
            "unlock_delay_s": float,
            "feeder_z_tolerance": float,
            "part_contact_pos": int,
            "max_output_hz": float,
        }
        unknown = set(data) - set(scalars) - {"initial_tcp", "holes", "feeders"}
        if unknown:
            logger.warning("world keys ignored: %s", sorted(unknown))
        tcp = [float(v) for v in data.get("initial_tcp", [0.3, 0.0, 0.2, 0.0, math.pi, 0.0])]
        if len(tcp) != 6:
            raise ValueError("initial_tcp needs 6 values")
        holes = [Circle(float(h["x"]), float(h["y"]), float(h.get("radius", 0.0001))) for h in data.get("holes", [])]
        feeders = [
            Circle(float(f["x"]), float(f["y"]), float(f.get("radius", 0.002)), float(f.get("z", 0.0)))
            for f in data.get("feeders", [])
        ]
        options = {key: kind(data[key]) for key, kind in scalars.items() if key in data}
        world = cls(initial_tcp=tcp, holes=holes, feeders=feeders, **options)
        if world.time_scale <= 0 or world.max_output_hz <= 0:
            raise ValueError("time_scale and max_output_hz must be positive")
        return world


@dataclass(frozen=True)
class Profile:
    """Distance along a line over time: from speed ``v0`` up to ``vmax`` with ``accel``, ending at rest at ``length``."""

    length: float
    v0: float
    vmax: float
    accel: float

    def phases(self) -> tuple[float, float, float, float]:
        """Peak speed and the durations of the accelerating, cruising and braking phases."""
        if self.length <= 0 or self.accel <= 0:
            return 0.0, 0.0, 0.0, 0.0
        peak = max(min(self.vmax, math.sqrt(self.accel * self.length + 0.5 * self.v0**2)), self.v0)
        t_acc = max(peak - self.v0, 0.0) / self.accel
        s_acc = (self.v0 + peak) / 2 * t_acc
        s_brake = peak**2 / (2 * self.accel)
        t_cruise = max(self.length - s_acc - s_brake, 0.0) / peak if peak > 0 else 0.0
        return peak, t_acc, t_cruise, peak / self.accel

    @property
    def duration(self) -> float:
        _, t_acc, t_cruise, t_brake = self.phases()
        return t_acc + t_cruise + t_brake

    def at(self, t: float) -> tuple[float, float]:
        """(distance, speed) ``t`` seconds after the start."""
        peak, t_acc, t_cruise, t_brake = self.phases()
        if t <= 0:
            return 0.0, self.v0
        if t < t_acc:
            return self.v0 * t + 0.5 * self.accel * t * t, self.v0 + self.accel * t
        s_acc = (self.v0 + peak) / 2 * t_acc
        if t < t_acc + t_cruise:
            return s_acc + peak * (t - t_acc), peak
        tb = t - t_acc - t_cruise
        if tb < t_brake:
            return min(
                s_acc + peak * t_cruise + peak * tb - 0.5 * self.accel * tb * tb, self.length
            ), peak - self.accel * tb
        return self.length, 0.0


def _distance(a: list[float], b: list[float]) -> float:
    return math.dist(a, b)


@dataclass
class Motion:
    """A straight-line move (or the braking of one) in simulated time."""

    start: list[float]
    target: list[float]
    profile: Profile
    t0: float
    move_number: int = 0
    is_async: bool = False
    is_stop: bool = False

    @classmethod
    def linear(cls, start: list[float], target: list[float], speed: float, accel: float, t0: float) -> Motion:
        length = _distance(start[:3], target[:3]) or _distance(start[3:], target[3:])
        return cls(list(start), list(target), Profile(length, 0.0, max(speed, 1e-6), max(accel, 1e-6)), t0)

    def fraction(self, t: float) -> float:
        if self.profile.length <= 0:
            return 1.0
        return min(self.profile.at(t - self.t0)[0] / self.profile.length, 1.0)

    def pose(self, t: float) -> list[float]:
        f = self.fraction(t)
        return [a + (b - a) * f for a, b in zip(self.start, self.target, strict=True)]

    def velocity(self, t: float) -> list[float]:
        if self.profile.length <= 0:
            return [0.0] * 6
        speed = self.profile.at(t - self.t0)[1]
        return [(b - a) / self.profile.length * speed for a, b in zip(self.start, self.target, strict=True)]

    def finished(self, t: float) -> bool:
        return t - self.t0 >= self.profile.duration

    def braking(self, t: float, decel: float) -> Motion:
        """The motion that brings this one to rest from where it is at ``t`` with deceleration ``decel``."""
        speed = self.profile.at(t - self.t0)[1]
        here = self.pose(t)
        if speed <= 0 or self.profile.length <= 0:
            return Motion(here, here, Profile(0.0, 0.0, 1.0, 1.0), t, self.move_number, self.is_async, True)
        decel = max(decel, 1e-6)
        length = speed**2 / (2 * decel)
        unit = [(b - a) / self.profile.length for a, b in zip(self.start, self.target, strict=True)]
        end = [h + u * length for h, u in zip(here, unit, strict=True)]
        return Motion(here, end, Profile(length, speed, speed, decel), t, self.move_number, self.is_async, True)


@dataclass
class Gripper:
    """A Robotiq 2F gripper behind the URCap socket: registers ACT, GTO, POS, SPE, FOR, STA, OBJ, FLT."""

    act: int = 0
    gto: int = 0
    sta: int = 0
    obj: int = 0
    flt: int = 0
    pos: float = 0.0
    pre: int = 0
    spe: int = 255
    force: int = 150
    target: float = 0.0
    activated_at: float | None = None
    holding: bool = False
    moving: bool = False

    def registers(self) -> dict[str, int]:
        return {
            "ACT": self.act,
            "GTO": self.gto,
            "STA": self.sta,
            "OBJ": self.obj,
            "FLT": self.flt,
            "POS": int(round(self.pos)),
            "PRE": self.pre,
            "SPE": self.spe,
            "FOR": self.force,
        }


# ---------------------------------------------------------------------------------------------------------- controller


class Controller:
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
        self.custom_program_until: float | None = None
        self.snapshot: dict[str, Any] = {}
        self._refresh_snapshot(self.now())

    # ----------------------------------------------------------------------------------------------------------- time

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
        else:
            self.velocity = [0.0] * 6
        self.actual, self.raw_force = self._contact(self.commanded, self.actual)
        motion = self.motion
        if motion is not None and motion.finished(t):
            if motion.is_stop or _distance(self.actual, motion.target) < 1e-7:
                self._finish_motion()

    def _maybe_die(self, t: float) -> None:
        motion = self.motion
        if motion is None or motion.is_stop or self.die_after_moves is None:
            return
        if motion.move_number == self.die_after_moves and t - motion.t0 >= motion.profile.duration / 2:
            logger.warning("dying halfway through move %d as configured", motion.move_number)
            logging.shutdown()
            os._exit(17)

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
        actual[2] = board_z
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

    # -------------------------------------------------------------------------------------------------------- program

    def load_script(self, script: str) -> None:
        """A program arrived on the script port: the ur_rtde control script is emulated, others end at once."""
        with self.lock:
            if not self.can_move():
                logger.warning("program refused: safety mode %d, robot mode %d", self.safety_mode, self.robot_mode)
                return
            if self.program_running:
                self._stop_program("replaced by a new program")
            if CONTROL_SCRIPT_MARKER in script:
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
            CMD_MOVEJ_IK: self._cmd_movel,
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
        target = [self._in_double(i) for i in range(6)]
        speed, accel, is_async = self._in_double(6), self._in_double(7), self._in_int(1) == 1
        self.move_count += 1
        logger.info(
            "move %d: moveL to %s v=%.4g a=%.4g async=%s", self.move_count, _fmt(target), speed, accel, is_async
        )
        if self.motion is not None and self.motion.is_async:
            self._write_async_progress(-1)
        motion = Motion.linear(self.commanded, target, speed, accel, t)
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

    # -------------------------------------------------------------------------------------------------------- gripper

    def gripper_set(self, name: str, value: int) -> None:
        with self.lock:
            g = self.gripper
            if name == "ACT":
                self._gripper_activate(value)
            elif name == "GTO":
                g.gto = value
                if value == 1:
                    self._gripper_go()
            elif name == "POS":
                g.pre = max(0, min(255, value))
                if g.gto == 1:
                    self._gripper_go()
            elif name == "SPE":
                g.spe = max(0, min(255, value))
            elif name == "FOR":
                g.force = max(0, min(255, value))
            else:
                logger.warning("gripper register %s set to %d: not emulated", name, value)

    def _gripper_activate(self, value: int) -> None:
        g = self.gripper
        g.act = value
        if value == 1 and g.sta != 3:
            g.sta, g.activated_at = 1, self.now()
        elif value == 0:
            g.sta, g.gto, g.obj, g.moving, g.holding, g.activated_at = 0, 0, 0, False, False, None

    def _gripper_go(self) -> None:
        g = self.gripper
        if g.sta != 3:
            logger.info("gripper not active: move ignored")
            return
        closing = g.pre > 100
        feeder = self._feeder_under_tcp() if closing else None
        if closing and feeder is not None and not g.holding:
            g.target, g.holding = float(min(g.pre, self.world.part_contact_pos)), True
            logger.info("gripper closes on a part at feeder (%.4f, %.4f)", feeder.x, feeder.y)
        else:
            if not closing and g.holding:
                logger.info("gripper releases the part")
            g.holding = g.holding and closing
            g.target = float(min(g.pre, self.world.part_contact_pos)) if g.holding else float(g.pre)
        g.moving, g.obj = True, 0

    def _feeder_under_tcp(self) -> Circle | None:
        x, y, z = self.actual[:3]
        tol = self.world.feeder_z_tolerance
        return next((f for f in self.world.feeders if f.contains(x, y) and abs(z - f.z) <= tol), None)

    def _step_gripper(self, t: float) -> None:
        g = self.gripper
        dt, self._gripper_t = max(t - self._gripper_t, 0.0), t
        if g.sta == 1 and g.activated_at is not None and t - g.activated_at >= 0.5:
            g.sta, g.pos, g.target = 3, 0.0, 0.0
        if not g.moving:
            return
        counts_per_s = 150.0 + 350.0 * g.spe / 255.0
        step = counts_per_s * dt
        if abs(g.target - g.pos) <= step:
            g.pos, g.moving = g.target, False
            g.obj = 2 if g.holding else 3
        else:
            g.pos += step if g.target > g.pos else -step

    def gripper_get(self, name: str) -> int | None:
        with self.lock:
            return self.gripper.registers().get(name)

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


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.5f}" for v in values) + "]"


# ------------------------------------------------------------------------------------------------------------- servers


class Listener:
    """A listening TCP socket whose connections each get a handler thread."""

    def __init__(self, host: str, port: int, name: str, handler: Callable[[socket.socket], None]) -> None:
        self.name = name
        self.handler = handler
        self.sock = socket.create_server((host, port))
        self.sock.settimeout(0.2)
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._accept_loop, name=f"{name}-accept", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _accept_loop(self) -> None:
        while not self.stopping.is_set():
            try:
                conn, peer = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            logger.debug("%s: connection from %s", self.name, peer)
            conn.settimeout(None)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._serve, args=(conn,), name=f"{self.name}-conn", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            self.handler(conn)
        except (ConnectionError, OSError) as exc:
            logger.debug("%s: connection ended: %s", self.name, exc)
        finally:
            conn.close()

    def close(self) -> None:
        self.stopping.set()
        self.sock.close()


class RtdeSession:
    """One RTDE client connection: recipe setup, then data packages out at the recipe frequency and in as registers."""

    def __init__(self, controller: Controller, conn: socket.socket, stopping: threading.Event) -> None:
        self.controller = controller
        self.conn = conn
        self.stopping = stopping
        self.send_lock = threading.Lock()
        self.output: rp.Recipe | None = None
        self.frequency = 125.0
        self.inputs: dict[int, rp.Recipe] = {}
        self.started = threading.Event()
        self.closed = threading.Event()

    def send(self, kind: int, payload: bytes = b"") -> None:
        with self.send_lock:
            self.conn.sendall(rp.encode_packet(kind, payload))

    def run(self) -> None:
        writer = threading.Thread(target=self._write_loop, name="rtde-out", daemon=True)
        writer.start()
        try:
            while not self.stopping.is_set():
                kind, payload = rp.read_packet(self.conn)
                self._handle(kind, payload)
        finally:
            self.closed.set()

    def _handle(self, kind: int, payload: bytes) -> None:
        if kind == rp.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None:
                logger.warning("rtde: data package for unknown input recipe %s", payload[:1].hex())
                return
            self.controller.set_inputs(recipe.unpack(payload[1:]))
        elif kind == rp.REQUEST_PROTOCOL_VERSION:
            self.send(kind, b"\x01")
        elif kind == rp.GET_URCONTROL_VERSION:
            self.send(kind, rp.controller_version_reply(*CONTROLLER_VERSION))
        elif kind == rp.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif kind == rp.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(payload)
        elif kind == rp.CONTROL_PACKAGE_START:
            self.started.set()
            self.send(kind, b"\x01")
        elif kind == rp.CONTROL_PACKAGE_PAUSE:
            self.started.clear()
            self.send(kind, b"\x01")
        elif kind == rp.TEXT_MESSAGE:
            logger.info("rtde: text message from client: %r", payload)
        else:
            logger.warning("rtde: unknown packet type %d (%d bytes)", kind, len(payload))

    def _setup_outputs(self, payload: bytes) -> None:
        frequency, names = rp.parse_output_setup(payload)
        recipe = rp.make_recipe(1, names)
        missing = [n for n, t in zip(recipe.names, recipe.types, strict=True) if t == rp.NOT_FOUND]
        if missing:
            logger.warning("rtde: output variables not found: %s", missing)
        else:
            self.output = recipe
            self.frequency = min(max(frequency, 1.0), self.controller.world.max_output_hz)
        logger.debug("rtde: output recipe at %.0f Hz: %s", frequency, recipe.names)
        self.send(rp.CONTROL_PACKAGE_SETUP_OUTPUTS, rp.setup_reply(recipe))

    def _setup_inputs(self, payload: bytes) -> None:
        recipe = rp.make_recipe(len(self.inputs) + 1, payload.decode("ascii", errors="replace"))
        if recipe.valid:
            self.inputs[recipe.recipe_id] = recipe
        else:
            logger.warning("rtde: input variables not found in %s", recipe.names)
        self.send(rp.CONTROL_PACKAGE_SETUP_INPUTS, rp.setup_reply(recipe))

    def _write_loop(self) -> None:
        next_at = time.monotonic()
        while not self.stopping.is_set() and not self.closed.is_set():
            if not self.started.wait(0.05):
                next_at = time.monotonic()
                continue
            recipe = self.output
            if recipe is not None:
                payload = recipe.pack(self.controller.snapshot)  # the snapshot is replaced, never mutated
                try:
                    self.send(rp.DATA_PACKAGE, payload)
                except OSError:
                    return
            next_at += 1.0 / self.frequency
            delay = next_at - time.monotonic()
            if delay < -0.05:
                next_at = time.monotonic()
            time.sleep(max(delay, 0.0005))


class Dashboard:
    """The dashboard server's line protocol (port 29999)."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.loaded = "/programs/rtde_control.urp"

    def serve(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        reader = conn.makefile("rb")
        for raw in reader:
            line = raw.decode("utf-8", errors="replace").strip()
            if not line:
                continue
            reply = self.answer(line)
            logger.debug("dashboard: %r -> %r", line, reply)
            conn.sendall(reply.encode() + b"\n")
            if line == "quit":
                return

    def answer(self, line: str) -> str:
        c = self.controller
        lower = line.lower()
        fixed = {
            "polyscopeversion": POLYSCOPE_VERSION,
            "get serial number": SERIAL_NUMBER,
            "get robot model": "UR5",
            "is in remote control": "true",
            "isprogramsaved": f"true {Path(self.loaded).name}",
            "get loaded program": f"Loaded program: {self.loaded}",
            "get operational mode": "NONE",
            "quit": "Disconnected",
            "close popup": "closing popup",
            "clear operational mode": "No longer controlling the operational mode.",
        }
        if lower in fixed:
            return fixed[lower]
        with c.lock:
            return self._stateful(lower, line)

    def _stateful(self, lower: str, line: str) -> str:
        c = self.controller
        if lower == "running":
            return f"Program running: {'true' if c.program_running else 'false'}"
        if lower == "robotmode":
            return f"Robotmode: {_ROBOT_MODE_NAMES.get(c.robot_mode, 'RUNNING')}"
        if lower in ("safetystatus", "safetymode"):
            return f"{line[0].upper()}{lower[1:]}: {_SAFETY_NAMES.get(c.safety_mode, 'NORMAL')}"
        if lower == "programstate":
            return f"{'PLAYING' if c.program_running else 'STOPPED'} {Path(self.loaded).name}"
        if lower == "stop":
            c.stop_program()
            return "Stopped"
        if lower == "pause":
            return "Pausing program"
        if lower == "play":
            return "Starting program"
        if lower.startswith("load "):
            self.loaded = line[5:].strip()
            return f"Loading program: {self.loaded}"
        if lower == "unlock protective stop":
            return c.unlock_protective_stop()
        if lower == "close safety popup":
            return "closing safety popup"
        if lower == "restart safety":
            c.restart_safety()
            return "Restarting safety"
        if lower == "power on":
            if c.safety_mode == SAFETY_NORMAL:
                c.robot_mode = ROBOT_MODE_IDLE
            return "Powering on"
        if lower == "power off":
            c.robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off"
        if lower == "brake release":
            if c.safety_mode == SAFETY_NORMAL:
                c.robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing"
        if lower.startswith("popup "):
            return "showing popup"
        if lower.startswith("addtolog "):
            return "Added log message"
        logger.warning("dashboard: unknown request %r", line)
        return f"could not understand: '{line}'"


_ROBOT_MODE_NAMES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
_SAFETY_NAMES = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}


class ScriptPort:
    """Port 30003: collects URScript text and hands each complete top-level program to the controller."""

    def __init__(self, controller: Controller, save_dir: Path | None) -> None:
        self.controller = controller
        self.save_dir = save_dir
        self.count = 0

    def serve(self, conn: socket.socket) -> None:
        buffer = ""
        selector = selectors.DefaultSelector()
        selector.register(conn, selectors.EVENT_READ)
        while True:
            ready = selector.select(timeout=0.05)
            if ready:
                chunk = conn.recv(65536)
                if not chunk:
                    break
                buffer += chunk.decode("utf-8", errors="replace")
                continue
            if buffer:
                self._deliver(buffer)
                buffer = ""
        if buffer:
            self._deliver(buffer)

    def _deliver(self, text: str) -> None:
        self.count += 1
        if self.save_dir is not None:
            (self.save_dir / f"script_{self.count:03d}.script").write_text(text)
        first = text.strip().splitlines()[0] if text.strip() else ""
        logger.info("script port: %d bytes received (%s)", len(text), first[:60])
        self.controller.load_script(text)


class GripperPort:
    """The Robotiq URCap socket (63352): ``SET NAME VALUE [NAME VALUE...]`` -> ``ack``; ``GET NAME`` -> ``NAME v``."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller

    def serve(self, conn: socket.socket) -> None:
        reader = conn.makefile("rb")
        for raw in reader:
            line = raw.decode("ascii", errors="replace").strip()
            if line:
                reply = self.answer(line)
                logger.debug("gripper: %r -> %r", line, reply)
                conn.sendall(reply.encode() + b"\n")

    def answer(self, line: str) -> str:
        words = line.split()
        verb, args = words[0].upper(), [w.upper() for w in words[1:]]
        if verb == "SET" and args and len(args) % 2 == 0:
            pairs = list(zip(args[0::2], args[1::2], strict=True))
            try:
                for name, text in pairs:
                    self.controller.gripper_set(name, int(text))
            except ValueError:
                return "?"
            return "ack"
        if verb == "GET" and len(args) == 1:
            value = self.controller.gripper_get(args[0])
            if value is not None:
                return f"{args[0]} {value:02d}" if args[0] == "FLT" else f"{args[0]} {value}"
        logger.warning("gripper: unknown request %r", line)
        return "?"


# ------------------------------------------------------------------------------------------------------------ process


class LoopbackServer:
    """All ports of one loopback controller plus the simulation clock."""

    def __init__(self, host: str, world: WorldConfig, die_after_moves: int | None, save_dir: Path | None) -> None:
        self.controller = Controller(world, die_after_moves)
        self.stopping = threading.Event()
        dashboard = Dashboard(self.controller)
        scripts = ScriptPort(self.controller, save_dir)
        gripper = GripperPort(self.controller)
        self.listeners = [
            Listener(host, DASHBOARD_PORT, "dashboard", dashboard.serve),
            Listener(host, SCRIPT_PORT, "script", scripts.serve),
            Listener(host, RTDE_PORT, "rtde", self._serve_rtde),
            Listener(host, GRIPPER_PORT, "gripper", gripper.serve),
        ]
        self.ticker = threading.Thread(target=self._tick_loop, name="tick", daemon=True)

    def _serve_rtde(self, conn: socket.socket) -> None:
        RtdeSession(self.controller, conn, self.stopping).run()

    def _tick_loop(self) -> None:
        next_at = time.monotonic()
        while not self.stopping.is_set():
            self.controller.tick()
            next_at += TICK_S
            delay = next_at - time.monotonic()
            if delay < -0.05:
                next_at = time.monotonic()
            time.sleep(max(delay, 0.0005))

    def start(self) -> None:
        self.ticker.start()
        for listener in self.listeners:
            listener.start()

    def close(self) -> None:
        self.stopping.set()
        for listener in self.listeners:
            listener.close()


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--host", default="127.0.0.2", help="loopback address to bind every port on")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--world", type=Path, help="world description (JSON)")
    source.add_argument("--cell", type=Path, help="build the world from this cell config and --recipe")
    parser.add_argument("--recipe", type=Path, help="the component whose hole and feeder the world has (with --cell)")
    parser.add_argument("--hole-offset-mm", type=float, nargs=2, default=None, help="true hole minus nominal (with --cell)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="motion runs this much faster (with --cell)")
    parser.add_argument("--die-after-moves", type=int, default=None, help="exit hard halfway through move N")
    parser.add_argument("--log", type=Path, default=None, help="debug log file (uploaded scripts are saved next to it)")
    return parser.parse_args(argv)


def _configure_logging(log_file: Path | None) -> None:
    root = logging.getLogger()
    root.setLevel(logging.DEBUG if log_file else logging.WARNING)
    stderr = logging.StreamHandler(sys.stderr)
    stderr.setLevel(logging.WARNING)
    stderr.setFormatter(logging.Formatter("loopback %(levelname)s %(message)s"))
    root.addHandler(stderr)
    if log_file is not None:
        handler = logging.FileHandler(log_file)
        handler.setFormatter(logging.Formatter("%(asctime)s %(threadName)s %(levelname)s %(message)s"))
        root.addHandler(handler)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    _configure_logging(args.log)
    if args.world is not None:
        world = WorldConfig.from_dict(json.loads(args.world.read_text()))
    else:
        if args.recipe is None:
            raise SystemExit("--cell needs --recipe")
        from tests.loopback.world import DEFAULT_HOLE_OFFSET_MM, world_for

        offset = tuple(args.hole_offset_mm) if args.hole_offset_mm else DEFAULT_HOLE_OFFSET_MM
        world = WorldConfig.from_dict(world_for(args.recipe, args.cell, offset, args.time_scale))
    save_dir = args.log.parent if args.log else None
    server = LoopbackServer(args.host, world, args.die_after_moves, save_dir)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        if signum == signal.SIGUSR1:
            server.controller.protective_stop()
        elif signum == signal.SIGUSR2:
            server.controller.emergency_stop()
        else:
            stop.set()

    for signum in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, on_signal)
    server.start()
    print("ready", flush=True)
    while not stop.is_set():
        time.sleep(0.05)
    logger.info("terminating")
    server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
