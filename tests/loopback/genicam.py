"""Aravis's GigE Vision camera emulator (`arv-fake-gv-camera-0.8`, Debian's aravis-tools) on the
loopback, started and stopped by the tests: a real GVCP/GVSP device whose frames and features the
GenICam driver reads as it reads a Basler's."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import time
from types import TracebackType
from typing import Any

EMULATOR = "arv-fake-gv-camera-0.8"
ADDRESS = "127.0.0.1"
SENSOR_PX = (2048, 2048)  # the emulator's sensor


def genicam_unavailable() -> str | None:
    """Why the GenICam tests cannot run here (None: they can)."""
    if shutil.which(EMULATOR) is None:
        return f"{EMULATOR} is not installed (Debian's aravis-tools; scripts/install.sh installs it)"
    try:
        importlib.import_module("aravis")
        importlib.import_module("gi.repository.Aravis")
    except ImportError as exc:
        return f"Aravis's Python bindings are not installed ({exc}; scripts/install.sh installs them)"
    return None


class FakeGigECamera:
    """Context manager: the emulator answering as `serial` on the loopback until the block ends
    (or `kill()`, a camera pulled off the network), dropping that share of its stream's packets."""

    def __init__(self, serial: str, start_timeout_s: float = 10.0, lost_packets_per_thousand: int = 0) -> None:
        self.serial = serial
        self._lost_per_thousand = lost_packets_per_thousand
        self.device_id = f"Aravis-Fake-{serial}"
        self._start_timeout_s = start_timeout_s
        self._process: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> FakeGigECamera:
        lossy = ["-r", str(self._lost_per_thousand)] if self._lost_per_thousand else []
        self._process = subprocess.Popen([EMULATOR, "-i", ADDRESS, "-s", self.serial, *lossy],
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        aravis = _aravis()
        deadline = time.monotonic() + self._start_timeout_s
        while time.monotonic() < deadline:
            aravis.update_device_list()
            if any(aravis.get_device_id(i) == self.device_id for i in range(aravis.get_n_devices())):
                return self
            if self._process.poll() is not None:
                break
            time.sleep(0.1)
        self.kill()
        raise RuntimeError(f"{EMULATOR} did not answer as {self.device_id} within {self._start_timeout_s} s")

    def kill(self) -> None:
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait(timeout=10)
        self._process = None

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.kill()


def _aravis() -> Any:
    importlib.import_module("aravis")
    return importlib.import_module("gi.repository.Aravis")
