"""The Robotiq 2F gripper: its registers, its simulation in the controller and the URCap socket (port 63352)."""

from __future__ import annotations

import logging
import socket
import threading
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

from tests.loopback.motion import Circle, WorldConfig

logger = logging.getLogger(__name__)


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


class GripperMixin:
    """The gripper part of ``Controller``: register writes and reads, and the jaw motion on each tick."""

    # Provided by Controller.
    lock: threading.RLock
    world: WorldConfig
    actual: list[float]
    gripper: Gripper
    _gripper_t: float
    _gripper_history: deque[tuple[float, dict[str, int]]]

    if TYPE_CHECKING:

        def now(self) -> float: ...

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
            self._remember_gripper_status()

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
        closing = g.pre > g.pos  # towards the closed end; a partial opening lets go like a full one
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
        self._remember_gripper_status()
        if not g.moving:
            return
        counts_per_s = 150.0 + 350.0 * g.spe / 255.0
        step = counts_per_s * dt
        if abs(g.target - g.pos) <= step:
            g.pos, g.moving = g.target, False
            g.obj = 2 if g.holding else 3
        else:
            g.pos += step if g.target > g.pos else -step

    def _remember_gripper_status(self) -> None:
        """What a GET will report `gripper_status_lag_s` from now."""
        history = self._gripper_history
        history.append((self.now(), self.gripper.registers()))
        while len(history) > 1 and history[1][0] <= self.now() - self.world.gripper_status_lag_s:
            history.popleft()

    def gripper_get(self, name: str) -> int | None:
        with self.lock:
            if self.world.gripper_status_lag_s <= 0 or not self._gripper_history:
                return self.gripper.registers().get(name)
            self._remember_gripper_status()
            return self._gripper_history[0][1].get(name)


class GripperPort:
    """The Robotiq URCap socket (63352): ``SET NAME VALUE [NAME VALUE...]`` -> ``ack``; ``GET NAME`` -> ``NAME v``."""

    def __init__(self, controller: GripperMixin) -> None:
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
