"""A GenICam camera that stops sending frames, or leaves the network, is a fault naming the camera
(its own module: the emulator it kills must be the only one on the loopback, which every emulator
shares)."""

from __future__ import annotations

import time

import pytest

from core.backend import PixelWindow
from core.errors import BackendError
from tests.loopback.genicam import FakeGigECamera, genicam_unavailable
from tests.test_genicam import calibration, source, wall_clock
from ur.genicam import GenICamCamera

UNAVAILABLE = genicam_unavailable()


@pytest.mark.slow
@pytest.mark.skipif(UNAVAILABLE is not None, reason=UNAVAILABLE or "")
def test_a_frame_that_never_comes_and_a_camera_pulled_off_the_network_are_faults_naming_the_camera() -> None:
    with FakeGigECamera("SC02") as fake:
        camera = GenICamCamera(calibration(), source(device="SC02", frame_timeout_s=0.5))
        camera.open()
        try:
            window = PixelWindow(x0=0, y0=0, width=64, height=64)
            camera.grab(window, wall_clock)
            camera._camera.set_trigger_source("Line0")  # the camera now waits for a line that never rises
            started = time.monotonic()
            with pytest.raises(BackendError, match="camera 'cam_left' .*no frame within 0.5 s of its trigger"):
                camera.grab(window, wall_clock)
            assert time.monotonic() - started < 1.5
            camera._camera.set_trigger_source("Software")
            camera.grab(window, wall_clock)
            fake.kill()
            started = time.monotonic()
            with pytest.raises(BackendError, match="camera 'cam_left'"):
                camera.grab(window, wall_clock)
            assert time.monotonic() - started < 5.0
        finally:
            camera.close()
