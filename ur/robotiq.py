"""Robotiq 2F gripper through the URCap's socket server: ASCII lines on TCP 63352.

`SET <VAR> <value>` is answered with `ack`; `GET <VAR>` with `<VAR> <value>`. OBJ reports the
object-detection status: 0 moving, 1 contact while opening, 2 contact while closing (a part is
held), 3 at the requested position (nothing in the way)."""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable

from core.errors import BackendError

logger = logging.getLogger(__name__)

POLL_S = 0.01
OBJECT_MOVING, OBJECT_OPENING_CONTACT, OBJECT_CLOSING_CONTACT, OBJECT_AT_POSITION = 0, 1, 2, 3


class RobotiqGripper:
    def __init__(self, host: str, port: int, timeout_s: float) -> None:
        self._address = (host, port)
        self._timeout_s = timeout_s
        self._socket: socket.socket | None = None
        self._buffer = b""

    @property
    def name(self) -> str:
        return f"Robotiq gripper at {self._address[0]}:{self._address[1]}"

    def connect(self) -> None:
        try:
            self._socket = socket.create_connection(self._address, timeout=self._timeout_s)
        except OSError as exc:
            raise BackendError(f"{self.name}: cannot connect ({exc}); is the Robotiq URCap installed and running?") from None
        self._socket.settimeout(self._timeout_s)

    def disconnect(self) -> None:
        if self._socket is not None:
            try:
                self._socket.close()
            finally:
                self._socket = None

    def _exchange(self, command: str) -> str:
        if self._socket is None:
            raise BackendError(f"{self.name}: not connected")
        try:
            self._socket.sendall(command.encode("ascii") + b"\n")
            while b"\n" not in self._buffer:
                chunk = self._socket.recv(1024)
                if not chunk:
                    raise BackendError(f"{self.name}: the gripper closed the connection during '{command}'")
                self._buffer += chunk
        except TimeoutError:
            raise BackendError(f"{self.name}: no answer to '{command}' within {self._timeout_s:.1f} s") from None
        except OSError as exc:
            raise BackendError(f"{self.name}: connection lost during '{command}' ({exc})") from None
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode("ascii", errors="replace").strip()

    def set(self, values: dict[str, int]) -> None:
        command = "SET " + " ".join(f"{name} {value}" for name, value in values.items())
        reply = self._exchange(command)
        if reply != "ack":
            raise BackendError(f"{self.name}: '{command}' was answered with '{reply}'")

    def get(self, variable: str) -> int:
        reply = self._exchange(f"GET {variable}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != variable or not parts[1].lstrip("-").isdigit():
            raise BackendError(f"{self.name}: unexpected answer '{reply}' to 'GET {variable}'")
        return int(parts[1])

    def activate(self) -> None:
        if self.get("STA") == 3:
            return
        self.set({"ACT": 1})
        self._wait(lambda: self.get("STA") == 3, "activation")
        self.set({"GTO": 1})

    def move(self, position: int, speed: int, force: int, wait: bool = True) -> int:
        """Move the fingers; returns the final object status (OBJECT_*), or, without `wait`, OBJECT_MOVING
        once the gripper has acknowledged the request."""
        fault = self.get("FLT")
        if fault != 0:
            raise BackendError(f"{self.name}: gripper fault {fault:02d}; clear it on the teach pendant")
        self.set({"POS": position, "SPE": speed, "FOR": force})
        self.set({"GTO": 1})
        # The status registers trail the commands: until PRE echoes this request, OBJ is still the
        # previous move's (ur_rtde's own RobotiqGripper waits the same way).
        self._wait(lambda: self.get("PRE") == position, f"acknowledging a move to {position}")
        if not wait:
            return OBJECT_MOVING
        status: list[int] = []

        def settled() -> bool:
            status[:] = [self.get("OBJ")]
            return status[0] != OBJECT_MOVING

        self._wait(settled, f"moving to {position}")
        return status[0]

    def _wait(self, condition: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self._timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise BackendError(f"{self.name}: {what} did not finish within {self._timeout_s:.1f} s")
            time.sleep(POLL_S)
