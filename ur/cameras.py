"""Table-mounted cameras: through OpenCV (a device, a video or stream, or a replayed set of images)
or, for machine-vision cameras, through Aravis (`ur/genicam.py`).

Frames are full-sensor images in the calibrated resolution; the requested window is cut from
them, so the crop code sees exactly what it sees in the simulator."""

from __future__ import annotations

import glob
import logging
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from core.backend import Frame, PixelWindow
from core.cell_config import CameraConfig
from core.errors import BackendError
from ur.config import CameraSettings, CameraSource, GenICamSource

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class Camera(Protocol):
    """What the UR backend asks of a camera driver: open and close, and one fresh frame of a window,
    stamped on the cell's clock."""

    @property
    def name(self) -> str: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def grab(self, window: PixelWindow, clock: Callable[[], float]) -> Frame: ...


class OpenCVCamera:
    def __init__(self, calibration: CameraConfig, source: CameraSource) -> None:
        self.calibration = calibration
        self.source = source
        self._capture: Any = None
        self._images: list[Path] = []
        self._next_image = 0

    @property
    def name(self) -> str:
        return self.calibration.name

    def _describe(self) -> str:
        return f"camera '{self.name}' (source {self.source.source!r})"

    def open(self) -> None:
        source = self.source.source
        if isinstance(source, str) and Path(source).suffix.lower() in IMAGE_SUFFIXES:
            self._images = [Path(p) for p in sorted(glob.glob(source))]
            if not self._images:
                raise BackendError(f"{self._describe()}: no image files match")
            return
        capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise BackendError(f"{self._describe()}: OpenCV cannot open it; check the device index, path or URL")
        intrinsics = self.calibration.intrinsics
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, intrinsics.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, intrinsics.height)
        self._capture = capture

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _read_bgr(self) -> NDArray[np.uint8]:
        if self._images:
            path = self._images[self._next_image % len(self._images)]
            self._next_image += 1
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise BackendError(f"{self._describe()}: cannot read {path}")
            return np.asarray(image, dtype=np.uint8)
        if self._capture is None:
            raise BackendError(f"{self._describe()}: capture before connect()")
        self._capture.grab()  # drop the frame buffered before the arm came to rest
        ok, image = self._capture.read()
        if not ok or image is None:
            raise BackendError(f"{self._describe()}: no frame (camera unplugged or stream ended?)")
        return np.asarray(image, dtype=np.uint8)

    def grab(self, window: PixelWindow, clock: Any) -> Frame:
        timestamp_s = clock()
        image = self._read_bgr()
        received_s = clock()
        intrinsics = self.calibration.intrinsics
        if image.shape[1] != intrinsics.width or image.shape[0] != intrinsics.height:
            raise BackendError(
                f"{self._describe()}: frames are {image.shape[1]}x{image.shape[0]} px but the calibration says "
                f"{intrinsics.width}x{intrinsics.height}; recalibrate or fix the camera's resolution"
            )
        x0, y0 = max(window.x0, 0), max(window.y0, 0)
        cut = image[y0 : y0 + window.height, x0 : x0 + window.width]
        if cut.shape[0] != window.height or cut.shape[1] != window.width:
            raise BackendError(f"{self._describe()}: window {window} lies outside the sensor")
        rgb = cv2.cvtColor(cut, cv2.COLOR_BGR2RGB)
        return Frame(self.name, np.ascontiguousarray(rgb), window, timestamp_s, received_s)


def camera_for(calibration: CameraConfig, source: CameraSettings) -> Camera:
    """The driver for a camera's source (`backend.cameras.<name>.driver`); GenICam's module, and so
    Aravis, only where a camera uses it."""
    if isinstance(source, GenICamSource):
        from ur.genicam import GenICamCamera

        return GenICamCamera(calibration, source)
    return OpenCVCamera(calibration, source)


def capture_all(
    cameras: Mapping[str, Camera], windows: dict[str, PixelWindow], clock: Any, together: bool = True,
    pool: ThreadPoolExecutor | None = None,
) -> dict[str, Frame]:
    """One fresh frame from each named camera: all grabs started at once (on `pool`, one thread per
    camera, or a pool made for this capture), or one after the other. Each frame is stamped when its
    grab started and when it was in memory, on the cell's clock."""
    unknown = set(windows) - set(cameras)
    if unknown:
        raise BackendError(f"no camera source configured for {sorted(unknown)} (backend.cameras)")
    if not together or len(windows) < 2:
        return {name: cameras[name].grab(window, clock) for name, window in windows.items()}
    if pool is None:
        with ThreadPoolExecutor(max_workers=len(windows), thread_name_prefix="camera") as own:
            return capture_all(cameras, windows, clock, together, own)
    grabs = {name: pool.submit(cameras[name].grab, window, clock) for name, window in windows.items()}
    return {name: grab.result() for name, grab in grabs.items()}
