"""A loopback UR controller (RTDE, dashboard, script port, Robotiq gripper socket) for tests of the UR backend.

``LoopbackController`` runs ``tests.loopback.ur_controller`` as a subprocess: ur_rtde's constructors hold the GIL
while they connect, so the server must never live in the test process.
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

logger = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]

__all__ = ["LoopbackController"]


class LoopbackController:
    """Context manager: the loopback controller bound to ``host`` (any 127.x.y.z), serving ``world``.

    ``with LoopbackController("127.0.0.2", {"initial_tcp": [0.1, 0.2, 0.05, 0, 3.14159, 0]}) as ctl: ...``
    Its debug log (and every uploaded script) goes to ``log_dir`` if given, else to a temporary folder.
    """

    def __init__(
        self,
        host: str,
        world: dict[str, Any],
        die_after_moves: int | None = None,
        ready_timeout_s: float = 15.0,
        log_dir: Path | None = None,
    ) -> None:
        self.host = host
        self.world = world
        self.die_after_moves = die_after_moves
        self.ready_timeout_s = ready_timeout_s
        self.log_dir = log_dir
        self.process: subprocess.Popen[str] | None = None
        self.clock_origin_s: float | None = None  # where its clock's zero lies on the host's monotonic clock
        self.log_path: Path | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None

    @property
    def pid(self) -> int:
        if self.process is None:
            raise RuntimeError("loopback controller not started")
        return self.process.pid

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def start(self) -> LoopbackController:
        self._tmp = tempfile.TemporaryDirectory(prefix="ur-loopback-")
        world_file = Path(self._tmp.name) / "world.json"
        world_file.write_text(json.dumps(self.world))
        log_dir = self.log_dir or Path(self._tmp.name)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / "controller.log"
        cmd = [sys.executable, "-m", "tests.loopback.ur_controller", "--host", self.host]
        cmd += ["--world", str(world_file), "--log", str(self.log_path)]
        if self.die_after_moves is not None:
            cmd += ["--die-after-moves", str(self.die_after_moves)]
        self.process = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
        self._wait_ready()
        logger.info("loopback controller on %s ready (pid %d)", self.host, self.process.pid)
        return self

    def _wait_ready(self) -> None:
        assert self.process is not None and self.process.stdout is not None
        with selectors.DefaultSelector() as selector:
            selector.register(self.process.stdout, selectors.EVENT_READ)
            deadline = time.monotonic() + self.ready_timeout_s
            while time.monotonic() < deadline:
                if not selector.select(timeout=0.1):
                    continue
                line = self.process.stdout.readline()
                words = line.split()
                if words and words[0] == "ready":
                    self.clock_origin_s = float(words[1])
                    return
                if not line:
                    break
        self.stop()
        raise RuntimeError(f"loopback controller on {self.host} did not become ready")

    def _signal(self, signum: int) -> None:
        if not self.alive:
            raise RuntimeError("loopback controller is not running")
        os.kill(self.pid, signum)

    def protective_stop(self) -> None:
        """SIGUSR1: the controller enters a protective stop (safety mode 3)."""
        self._signal(signal.SIGUSR1)

    def emergency_stop(self) -> None:
        """SIGUSR2: the controller enters an emergency stop (safety mode 7, robot powered off)."""
        self._signal(signal.SIGUSR2)

    def kill(self) -> None:
        """SIGKILL: the controller vanishes at once, as if it crashed."""
        if self.process is not None and self.alive:
            self.process.kill()
            self.process.wait(timeout=5)

    def stop(self, grace_s: float = 3.0) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``; removes the temporary folder."""
        if self.process is not None:
            if self.alive:
                self.process.terminate()
                try:
                    self.process.wait(timeout=grace_s)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait(timeout=5)
            if self.process.stdout is not None:
                self.process.stdout.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> LoopbackController:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
