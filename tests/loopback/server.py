"""Every port of one loopback controller, each behind a ``Listener``, plus the simulation clock."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

from tests.loopback.constants import DASHBOARD_PORT, GRIPPER_PORT, RTDE_PORT, SCRIPT_PORT, TICK_S
from tests.loopback.controller import Controller
from tests.loopback.dashboard import Dashboard, ScriptPort
from tests.loopback.gripper import GripperPort
from tests.loopback.motion import WorldConfig
from tests.loopback.rtde_server import RtdeSession

logger = logging.getLogger(__name__)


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


class LoopbackServer:
    """All ports of one loopback controller plus the simulation clock."""

    def __init__(self, host: str, world: WorldConfig, die_after_moves: int | None, save_dir: Path | None) -> None:
        self.controller = Controller(world, die_after_moves)
        self.stopping = threading.Event()
        self.rtde_connections = 0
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
        self.rtde_connections += 1
        if self.rtde_connections > self.controller.world.rtde_answered_connections:
            logger.info("rtde: connection %d accepted and left unanswered", self.rtde_connections)
            self.stopping.wait()  # the socket stays open; nothing is read or sent
            return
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
