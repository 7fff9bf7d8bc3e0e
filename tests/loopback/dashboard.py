"""The dashboard server (port 29999) and the script port (30003) where programs are uploaded."""

from __future__ import annotations

import logging
import selectors
import socket
from pathlib import Path

from tests.loopback.constants import (
    POLYSCOPE_VERSION,
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    SAFETY_NORMAL,
    SERIAL_NUMBER,
)
from tests.loopback.controller import Controller

logger = logging.getLogger(__name__)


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
