"""The GenICam camera driver against Aravis's GigE Vision camera emulator on the loopback: discovery,
features set and read back, the readout region, software-triggered frames stamped on the cell's clock,
and a camera that stops answering."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from pydantic import ValidationError

from core.backend import PixelWindow
from core.cell_config import CameraConfig, load_cell_config
from core.errors import BackendError
from tests.conftest import SIM_CELL
from tests.loopback.genicam import SENSOR_PX, FakeGigECamera, genicam_unavailable
from ur.config import CameraSource, GenICamSource, URBackendConfig
from ur.genicam import ClockBounds, GenICamCamera, to_rgb

UNAVAILABLE = genicam_unavailable()
# Tests with the emulator are in the slow tier: its discovery waits out a broadcast each time a camera opens.
SERIAL = "SC01"


def calibration(width: int = SENSOR_PX[0], height: int = SENSOR_PX[1]) -> CameraConfig:
    camera = load_cell_config(SIM_CELL).cameras[0]
    intrinsics = camera.intrinsics.model_copy(update={"width": width, "height": height, "cx": width / 2, "cy": height / 2})
    return camera.model_copy(update={"intrinsics": intrinsics})


def source(**changes: object) -> GenICamSource:
    return GenICamSource.model_validate({"driver": "genicam", "device": SERIAL, "exposure_us": 20000.0, **changes})


@pytest.fixture(scope="module")
def emulator() -> Iterator[FakeGigECamera]:
    if UNAVAILABLE is not None:
        pytest.skip(UNAVAILABLE)
    with FakeGigECamera(SERIAL) as fake:
        yield fake


def wall_clock() -> float:
    """The cell's clock in these tests: the host's monotonic clock."""
    return time.monotonic()


@pytest.mark.slow
@pytest.mark.skipif(UNAVAILABLE is not None, reason=UNAVAILABLE or "")
def test_a_camera_is_found_by_serial_and_its_features_read_back(emulator: FakeGigECamera) -> None:
    camera = GenICamCamera(calibration(), source(gain_db=2.0))
    camera.open()
    try:
        assert camera.exposure_s == pytest.approx(0.020, rel=0.02)
        assert camera._camera.get_pixel_format_as_string() == "Mono8"
        assert camera._camera.get_gain() == pytest.approx(2.0, abs=0.5)
        assert camera._camera.get_device_serial_number() == SERIAL
    finally:
        camera.close()
    by_id = GenICamCamera(calibration(), source(device=emulator.device_id))
    by_id.open()
    by_id.close()


@pytest.mark.slow
@pytest.mark.skipif(UNAVAILABLE is not None, reason=UNAVAILABLE or "")
@pytest.mark.parametrize(("changes", "field", "says"), [
    ({"device": "NO-SUCH-CAMERA"}, "device", f"Aravis-Fake-{SERIAL}"),
    ({"pixel_format": "BayerRG12p"}, "pixel_format", "BayerRG12p is not offered (it offers "),
    ({"pixel_format": "Mono16"}, "pixel_format", "Mono16 is not one the cell converts"),
    ({"exposure_us": 1e9}, "exposure_us", "outside what it accepts"),
])
def test_a_camera_that_cannot_do_what_the_config_asks_names_the_camera_and_the_feature(
    emulator: FakeGigECamera, changes: dict[str, object], field: str, says: str,
) -> None:
    with pytest.raises(BackendError) as error:
        GenICamCamera(calibration(), source(**changes)).open()
    message = str(error.value)
    assert message.startswith(f"backend.cameras.cam_left.{field}: camera 'cam_left'") and says in message, message


@pytest.mark.slow
@pytest.mark.skipif(UNAVAILABLE is not None, reason=UNAVAILABLE or "")
def test_a_sensor_other_than_the_calibrated_one_is_refused(emulator: FakeGigECamera) -> None:
    with pytest.raises(BackendError, match="its sensor is 2048x2048 px but the calibration says 2448x2048"):
        GenICamCamera(calibration(2448, 2048), source()).open()


@pytest.mark.slow
@pytest.mark.skipif(UNAVAILABLE is not None, reason=UNAVAILABLE or "")
def test_triggered_frames_hold_the_window_carry_their_exposure_and_are_stamped_on_the_cells_clock(emulator: FakeGigECamera) -> None:
    # The emulator stamps a triggered frame on the first of its 25 Hz ticks after the trigger, later when its
    # thread waits for a busy CPU: a latency of 0 to 100 ms (a real camera stamps its exposure's start
    # microseconds after the trigger).
    latency_max_s = 0.1
    camera = GenICamCamera(calibration(), source(trigger_latency_s=(0.0, latency_max_s)))
    camera.open()
    try:
        assert camera._camera.get_frame_rate() == pytest.approx(25.0)
        window = PixelWindow(x0=901, y0=603, width=320, height=320)
        frames, sent = [], []
        for _ in range(8):
            sent.append(wall_clock())
            frames.append(camera.grab(window, wall_clock))
        region = tuple(int(v) for v in camera._camera.get_region())
        # the emulator stamps frames with the host's real-time clock: its offset to the monotonic clock is the truth
        truth_offset = time.monotonic() - time.time()
    finally:
        camera.close()
    x, y, width, height = region
    assert x <= 901 and y <= 603 and x + width >= 1221 and y + height >= 923 and width * height < SENSOR_PX[0] * SENSOR_PX[1] / 4, region
    for frame, before in zip(frames, sent, strict=True):
        assert frame.image.shape == (320, 320, 3) and frame.window == window
        assert frame.exposure_s == pytest.approx(0.020, rel=0.02)
        assert frame.received_s is not None and before - latency_max_s < frame.timestamp_s < frame.received_s + latency_max_s
    stamps = [frame.timestamp_s for frame in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), "stamps keep order"
    uncertainty = camera.clock_uncertainty_s
    assert uncertainty is not None and uncertainty < latency_max_s / 2, "eight frames know the clock better than one"
    offset = camera.clock.offset_s
    assert offset is not None and abs(offset - truth_offset) <= uncertainty + 0.001, "the camera's clock lies within the stated bound"
    assert len({frame.image.tobytes() for frame in frames}) > 1, "each frame a new exposure"


def test_the_clock_bounds_intersect_and_start_again_after_a_drift() -> None:
    bounds = ClockBounds(window=4)
    bounds.observe(10.000, 10.004)
    bounds.observe(10.001, 10.006)
    assert bounds.offset_s == pytest.approx(10.0025) and bounds.uncertainty_s == pytest.approx(0.0015)
    bounds.observe(10.010, 10.012)  # disagrees with both: the clocks drifted
    assert bounds.offset_s == pytest.approx(10.011) and bounds.uncertainty_s == pytest.approx(0.001)


@pytest.mark.parametrize("pattern", ["BayerRG8", "BayerGR8", "BayerBG8", "BayerGB8"])
def test_a_bayer_mosaic_of_a_red_scene_is_red(pattern: str) -> None:
    """Each GenICam pattern names the colour of the origin's pixel, then its right neighbour's."""
    colours = {"R": 0, "G": 1, "B": 2}
    order = pattern.removeprefix("Bayer").removesuffix("8")
    layout = {(0, 0): order[0], (0, 1): order[1], (1, 0): {"RG": "G", "GR": "B", "BG": "G", "GB": "R"}[order],
              (1, 1): {"RG": "B", "GR": "G", "BG": "R", "GB": "G"}[order]}
    scene = np.zeros((8, 8, 3), dtype=np.uint8)
    scene[..., 0] = 200
    mosaic = np.zeros((8, 8), dtype=np.uint8)
    for (dy, dx), colour in layout.items():
        mosaic[dy::2, dx::2] = scene[dy::2, dx::2, colours[colour]]
    rgb = to_rgb(mosaic.tobytes(), 8, 8, pattern)
    assert rgb[2:6, 2:6, 0].min() > 150 and rgb[2:6, 2:6, 1:].max() < 50, rgb[3, 3]
    grey = to_rgb(mosaic.tobytes(), 8, 8, "Mono8")
    assert np.array_equal(grey[..., 0], mosaic) and np.array_equal(grey[..., 0], grey[..., 2])


def test_a_camera_source_is_opencv_unless_it_names_genicam() -> None:
    backend = {"type": "ur", "robot": {"host": "127.0.0.1"},
               "cameras": {"cam_left": {"source": 0}, "cam_right": {"driver": "genicam", "device": "40012345", "exposure_us": 8000}}}
    settings = URBackendConfig.model_validate(backend)
    assert isinstance(settings.cameras["cam_left"], CameraSource) and isinstance(settings.cameras["cam_right"], GenICamSource)
    with pytest.raises(ValidationError, match="exposure_us"):
        URBackendConfig.model_validate({**backend, "cameras": {"cam_left": {"driver": "genicam", "device": "x", "exposure_us": -1}}})
    with pytest.raises(ValidationError, match="source"):
        URBackendConfig.model_validate({**backend, "cameras": {"cam_left": {"driver": "genicam", "device": "x", "source": 0}}})
