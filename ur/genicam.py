"""Machine-vision cameras through Aravis (GigE Vision and USB3 Vision, GenICam features).

When the cell connects, each camera is opened by its device id, serial number or address; its
pixel format, exposure time and gain are set and read back (a value the camera refuses or changes is
a configuration error naming the camera and the feature); its sensor must be the calibrated one; it
streams into a pool of buffers, each frame on the trigger the cell config names.

Where a frame was exposed, on the cell's clock: the camera stamps every frame with its own clock. For a
software trigger the host stamps the command before it is sent and after it is acknowledged, and the
camera's stamp lies between the first plus the trigger's earliest latency and the second plus its
latest (`trigger_latency_s`); each frame so bounds the offset between the two clocks from both sides. The bounds of the recent frames are intersected
(the latest alone once they disagree, as after a drift) and the middle taken: `clock_uncertainty_s`
is half the width left, how well the camera's clock is known on the host's."""

from __future__ import annotations

import collections
import importlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.backend import Frame, PixelWindow
from core.cell_config import CameraConfig
from core.errors import BackendError
from ur.config import GenICamSource

logger = logging.getLogger(__name__)

CLOCK_WINDOW = 32  # frames whose bounds are intersected
CONVERTIBLE = ("Mono8", "RGB8", "BGR8", "BayerRG8", "BayerGR8", "BayerBG8", "BayerGB8")
EXPOSURE_READBACK_TOLERANCE = 0.02  # a camera rounds its exposure to its own steps: within 2 %, or it refused


def load_aravis() -> Any:
    """Aravis's GObject bindings (the `genicam` extra: aravis-python and PyGObject), imported only
    when a GenICam camera is opened."""
    try:
        importlib.import_module("aravis")  # loads the wheel's libaravis and points GI at its typelib
        return importlib.import_module("gi.repository.Aravis")
    except ImportError as exc:
        raise BackendError(f"GenICam cameras need Aravis and PyGObject ({exc}): bash scripts/install.sh installs them "
                           "(or pip install -e '.[genicam]' with Debian's libgirepository1.0-dev and libcairo2-dev)") from exc


@dataclass
class ClockBounds:
    """host = camera + offset, the offset known to lie in [low, high] from each frame."""

    window: int = CLOCK_WINDOW

    def __post_init__(self) -> None:
        self._bounds: collections.deque[tuple[float, float]] = collections.deque(maxlen=self.window)

    def observe(self, low: float, high: float) -> None:
        self._bounds.append((low, high))

    def _intersection(self) -> tuple[float, float] | None:
        if not self._bounds:
            return None
        low, high = max(b[0] for b in self._bounds), min(b[1] for b in self._bounds)
        if low > high:  # the clocks drifted apart beyond the bounds: start again from the latest
            latest = self._bounds[-1]
            self._bounds.clear()
            self._bounds.append(latest)
            return latest
        return low, high

    @property
    def offset_s(self) -> float | None:
        bounds = self._intersection()
        return None if bounds is None else 0.5 * (bounds[0] + bounds[1])

    @property
    def uncertainty_s(self) -> float | None:
        bounds = self._intersection()
        return None if bounds is None else 0.5 * (bounds[1] - bounds[0])


def _aligned_region(window: PixelWindow, sensor: tuple[int, int], increments: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The smallest region the camera accepts (offsets and sizes on its increments) that holds `window`."""
    x_step, y_step, w_step, h_step = (max(int(i), 1) for i in increments)
    x = (max(window.x0, 0) // x_step) * x_step
    y = (max(window.y0, 0) // y_step) * y_step
    width = -(-(window.x0 + window.width - x) // w_step) * w_step
    height = -(-(window.y0 + window.height - y) // h_step) * h_step
    return x, y, min(width, sensor[0] - x), min(height, sensor[1] - y)


def to_rgb(data: bytes, width: int, height: int, pixel_format: str) -> NDArray[np.uint8]:
    """A frame's bytes as an RGB image (Mono8 as grey in all three channels, Bayer demosaiced)."""
    raw = np.frombuffer(data, dtype=np.uint8)
    if pixel_format == "Mono8":
        grey = raw[: width * height].reshape(height, width)
        return np.repeat(grey[:, :, None], 3, axis=2)
    if pixel_format == "RGB8":
        return raw[: width * height * 3].reshape(height, width, 3).copy()
    if pixel_format == "BGR8":
        return np.ascontiguousarray(raw[: width * height * 3].reshape(height, width, 3)[:, :, ::-1])
    # OpenCV names a mosaic by the second row's second and third pixels: GenICam's RG (red at the
    # origin) is OpenCV's BG.
    bayer = {"BayerRG8": cv2.COLOR_BayerBG2RGB, "BayerGR8": cv2.COLOR_BayerGB2RGB, "BayerBG8": cv2.COLOR_BayerRG2RGB,
             "BayerGB8": cv2.COLOR_BayerGR2RGB}.get(pixel_format)
    if bayer is None:
        raise BackendError(f"pixel format {pixel_format} is not one the cell converts ({', '.join(CONVERTIBLE)})")
    return np.asarray(cv2.cvtColor(raw[: width * height].reshape(height, width), bayer), dtype=np.uint8)



class GenICamCamera:
    """One camera; no I/O before `open()`. `grab` is called from one thread at a time."""

    def __init__(self, calibration: CameraConfig, source: GenICamSource) -> None:
        self.calibration = calibration
        self.source = source
        self.clock = ClockBounds()
        self._aravis: Any = None
        self._camera: Any = None
        self._stream: Any = None
        self._region: tuple[int, int, int, int] | None = None
        self._sensor_px: tuple[int, int] | None = None
        self._lost = False
        self._increments: tuple[int, int, int, int] | None = None
        self._exposure_s = 0.0

    @property
    def name(self) -> str:
        return self.calibration.name

    @property
    def exposure_s(self) -> float:
        return self._exposure_s

    @property
    def clock_uncertainty_s(self) -> float | None:
        return self.clock.uncertainty_s

    def _describe(self) -> str:
        return f"camera '{self.name}' ({self.source.describe})"

    def _feature_error(self, feature: str, problem: str) -> BackendError:
        return BackendError(f"backend.cameras.{self.name}.{feature}: {self._describe()}: {problem}")

    # -- connect ---------------------------------------------------------------------------------
    def open(self) -> None:
        aravis = self._aravis = load_aravis()
        glib = importlib.import_module("gi.repository.GLib")
        aravis.update_device_list()
        devices = [(aravis.get_device_id(i), aravis.get_device_serial_nbr(i), aravis.get_device_address(i))
                   for i in range(aravis.get_n_devices())]
        matches = [device_id for device_id, serial, address in devices if self.source.device in (device_id, serial, address)]
        if not matches:
            found = ", ".join(f"{device_id} (serial {serial}, {address})" for device_id, serial, address in devices) or "none"
            raise self._feature_error("device", f"no camera answers to it; cameras answering: {found}")
        try:
            self._camera = aravis.Camera.new(matches[0])
        except glib.Error as exc:
            raise self._feature_error("device", f"cannot be opened: {exc.message}") from exc
        try:
            self._configure()
            self._start(self._full_region())
        except glib.Error as exc:
            self.close()
            raise BackendError(f"{self._describe()}: {exc.message}") from exc
        except BaseException:
            self.close()
            raise
        logger.info("%s: %s, exposure %.0f us, sensor %dx%d", self._describe(), self.source.pixel_format,
                    self._exposure_s * 1e6, *self._sensor())

    def _sensor(self) -> tuple[int, int]:
        if self._sensor_px is None:
            width, height = self._camera.get_sensor_size()
            self._sensor_px = (int(width), int(height))
        return self._sensor_px

    def _full_region(self) -> tuple[int, int, int, int]:
        return (0, 0, *self._sensor())

    def _configure(self) -> None:
        camera, source = self._camera, self.source
        intrinsics = self.calibration.intrinsics
        if self._sensor() != (intrinsics.width, intrinsics.height):
            width, height = self._sensor()
            raise self._feature_error("device", f"its sensor is {width}x{height} px but the calibration says "
                                                f"{intrinsics.width}x{intrinsics.height}; recalibrate or name the right camera")
        offered = list(camera.dup_available_pixel_formats_as_strings())
        if source.pixel_format not in offered:
            raise self._feature_error("pixel_format", f"{source.pixel_format} is not offered (it offers {', '.join(offered)})")
        if source.pixel_format not in CONVERTIBLE:
            raise self._feature_error("pixel_format", f"{source.pixel_format} is not one the cell converts ({', '.join(CONVERTIBLE)})")
        camera.set_pixel_format_from_string(source.pixel_format)
        low, high = camera.get_exposure_time_bounds()
        if not low <= source.exposure_us <= high:
            raise self._feature_error("exposure_us", f"{source.exposure_us:g} us is outside what it accepts ({low:g}-{high:g} us)")
        camera.set_exposure_time(source.exposure_us)
        exposure_us = float(camera.get_exposure_time())
        if abs(exposure_us - source.exposure_us) > EXPOSURE_READBACK_TOLERANCE * source.exposure_us:
            raise self._feature_error("exposure_us", f"asked {source.exposure_us:g} us, it reads back {exposure_us:g} us")
        self._exposure_s = exposure_us * 1e-6
        if source.gain_db is not None:
            if not camera.is_gain_available():
                raise self._feature_error("gain_db", "it has no gain feature")
            low, high = camera.get_gain_bounds()
            if not low <= source.gain_db <= high:
                raise self._feature_error("gain_db", f"{source.gain_db:g} dB is outside what it accepts ({low:g}-{high:g})")
            camera.set_gain(source.gain_db)
        camera.set_trigger("Software")

    def _start(self, region: tuple[int, int, int, int]) -> None:
        """(Re)start the stream on `region`: a new region changes the payload, so new buffers."""
        camera = self._camera
        if self._stream is not None:
            camera.stop_acquisition()
            self._stream = None
        camera.set_region(*region)
        read_back = tuple(int(v) for v in camera.get_region())
        if read_back != region:
            raise self._feature_error("device", f"region {region} reads back as {read_back}")
        self._region = region
        stream = camera.create_stream(None, None)
        payload = camera.get_payload()
        for _ in range(self.source.buffers):
            stream.push_buffer(self._aravis.Buffer.new_allocate(payload))
        self._stream = stream
        camera.start_acquisition()

    def close(self) -> None:
        """Stop the stream and give up control of the camera (a GigE Vision camera obeys one
        controller at a time: until released, or its heartbeat times out, no other can set it)."""
        if self._camera is not None and not self._lost:  # a camera that stopped answering is not asked again
            glib = importlib.import_module("gi.repository.GLib")
            try:
                if self._stream is not None:
                    self._camera.stop_acquisition()
                device = self._camera.get_device()
                if hasattr(device, "leave_control"):
                    device.leave_control()
            except glib.Error as exc:  # a camera gone from the network cannot be told; the close goes on
                logger.warning("%s: could not stop it or release its control on close: %s", self._describe(), exc.message)
        # Releasing a camera that stopped answering waits out its link's retries (Aravis: about 5 s for its
        # stream and 5 s for the device), holding the interpreter meanwhile.
        self._stream = None
        self._camera = None
        self._region = None
        self._sensor_px = None
        self._increments = None
        self._lost = False

    # -- frames ----------------------------------------------------------------------------------
    def _region_for(self, window: PixelWindow) -> tuple[int, int, int, int]:
        if self._increments is None:
            camera = self._camera
            self._increments = (camera.get_x_offset_increment(), camera.get_y_offset_increment(),
                                camera.get_width_increment(), camera.get_height_increment())
        return _aligned_region(window, self._sensor(), self._increments)

    def _drop_stale(self) -> None:
        while (buffer := self._stream.try_pop_buffer()) is not None:
            self._stream.push_buffer(buffer)

    def grab(self, window: PixelWindow, clock: Callable[[], float]) -> Frame:
        if self._camera is None or self._stream is None:
            raise BackendError(f"{self._describe()}: capture before connect()")
        width, height = self._sensor()  # read when it opened
        if window.x0 < 0 or window.y0 < 0 or window.x0 + window.width > width or window.y0 + window.height > height:
            raise BackendError(f"{self._describe()}: window {window} lies outside the sensor")
        for attempt in range(self.source.incomplete_retries + 1):
            frame = self._triggered_frame(window, clock)
            if isinstance(frame, Frame):
                return frame
            if attempt < self.source.incomplete_retries:
                logger.warning("%s: frame incomplete (%s), triggered again (%d of %d retries)", self._describe(), frame,
                               attempt + 1, self.source.incomplete_retries)
        raise BackendError(f"{self._describe()}: {self.source.incomplete_retries + 1} frames in a row incomplete "
                           f"({frame}): packets lost on its link?")

    def _triggered_frame(self, window: PixelWindow, clock: Callable[[], float]) -> Frame | str:
        """One software-triggered frame holding `window`, or the buffer status of one that came incomplete."""
        glib = importlib.import_module("gi.repository.GLib")
        try:
            region = self._region_for(window)
            if region != self._region:  # the sensor reads out only the window: what the cell's clock charges for
                self._start(region)
            self._drop_stale()
            sent_s = clock()
            self._camera.software_trigger()
            acknowledged_s = clock()
            buffer = self._stream.timeout_pop_buffer(int(self.source.frame_timeout_s * 1e6))
            received_s = clock()
        except glib.Error as exc:
            self._lost = True
            raise BackendError(f"{self._describe()}: {exc.message} (unplugged, powered off or its link down?)") from exc
        if buffer is None:
            raise BackendError(f"{self._describe()}: no frame within {self.source.frame_timeout_s:g} s of its trigger "
                               "(unplugged, powered off or its link down?)")
        try:
            status = buffer.get_status()
            if status != self._aravis.BufferStatus.SUCCESS:
                return str(status.value_nick)
            camera_s = buffer.get_timestamp() * 1e-9
            earliest, latest = self.source.trigger_latency_s
            self.clock.observe(sent_s + earliest - camera_s, acknowledged_s + latest - camera_s)
            offset = self.clock.offset_s
            assert offset is not None
            x, y = buffer.get_image_x(), buffer.get_image_y()
            image = to_rgb(buffer.get_data(), buffer.get_image_width(), buffer.get_image_height(), self.source.pixel_format)
        finally:
            self._stream.push_buffer(buffer)
        cut = image[window.y0 - y : window.y0 - y + window.height, window.x0 - x : window.x0 - x + window.width]
        if cut.shape[:2] != (window.height, window.width):
            raise BackendError(f"{self._describe()}: its frame ({image.shape[1]}x{image.shape[0]} at {x},{y}) does not hold window {window}")
        return Frame(self.name, np.ascontiguousarray(cut), window, camera_s + offset, received_s, self._exposure_s)
