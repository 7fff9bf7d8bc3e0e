"""The RTDE server side (port 30004): recipe setup, input registers in, state data packages out."""

from __future__ import annotations

import logging
import socket
import threading
import time

from tests.loopback import rtde_protocol as rp
from tests.loopback.constants import CONTROLLER_VERSION
from tests.loopback.controller import Controller

logger = logging.getLogger(__name__)


class RtdeSession:
    """One RTDE client connection: recipe setup, then data packages out at the recipe frequency and in as registers."""

    malformed_sent = False  # one malformed packet per controller process (world.malformed_packet_after_s)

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
        streaming_since: float | None = None
        malformed_after = self.controller.world.malformed_packet_after_s
        while not self.stopping.is_set() and not self.closed.is_set():
            if not self.started.wait(0.05):
                next_at = time.monotonic()
                continue
            streaming_since = streaming_since or time.monotonic()
            if malformed_after > 0 and time.monotonic() - streaming_since > malformed_after and not RtdeSession.malformed_sent:
                RtdeSession.malformed_sent = True
                logger.info("rtde: sending a packet whose size field (2) is shorter than its header")
                with self.send_lock:
                    self.conn.sendall(rp.HEADER.pack(2, rp.DATA_PACKAGE) + b"\x00" * 16)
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
