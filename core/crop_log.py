"""The crops each servo iteration saw, kept beside a run's snapshots for people to look at.

Crops are small (JPEG, a few kB each); they are encoded and written on a thread of their own so
that servoing never waits on the disk. `geometry.json` says, per component and camera, how a
correction along the camera's error direction appears in its crop (pixels per millimetre)."""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from core.crops import ServoViews
from core.workspace import CROPS_DIR

logger = logging.getLogger(__name__)

GEOMETRY_FILE = "geometry.json"
JPEG_QUALITY = 90


def error_direction_px_per_mm(views: ServoViews) -> dict[str, dict[str, Any]]:
    """Per camera: the crop's size and span and the image vector (x right, y down) of a 1 mm move
    along the camera's error direction u_j."""
    geometry: dict[str, dict[str, Any]] = {}
    for name, crop in views.crops.items():
        cell_from_camera = views.cameras[name].extrinsics.cell_from_camera().rotation
        cell_from_virtual = cell_from_camera @ crop.camera_from_virtual
        along = cell_from_virtual.T @ np.asarray(crop.error_direction, dtype=float)
        px_per_mm = crop.size_px / (crop.span_m * 1e3)
        geometry[name] = {
            "size_px": crop.size_px,
            "span_mm": round(crop.span_m * 1e3, 6),
            "error_direction_px_per_mm": [round(float(along[0]) * px_per_mm, 6), round(float(along[1]) * px_per_mm, 6)],
        }
    return geometry


class CropLog:
    """Writes `<component>-<n>_<camera>.jpg` into `<run_dir>/crops/`; `save()` returns the names
    relative to the run directory at once, the files follow on the writer thread."""

    def __init__(self, run_dir: Path) -> None:
        self._run_dir = run_dir
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._geometry: dict[str, Any] = {}
        self._executor: ThreadPoolExecutor | None = None
        self._stopped = False

    def stop(self) -> None:
        """Keep no further crops (the records' disk budget is spent); `save()` returns no names."""
        with self._lock:
            self._stopped = True

    def describe(self, component: str, views: ServoViews) -> None:
        """Record how `component`'s crops are cut (written with its first crops)."""
        with self._lock:
            self._geometry[component] = error_direction_px_per_mm(views)

    def save(self, component: str, crops: Mapping[str, np.ndarray]) -> dict[str, str]:
        with self._lock:
            if self._stopped:
                return {}
            index = self._counts.get(component, 0)
            self._counts[component] = index + 1
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="crop-log")
            names = {camera: f"{CROPS_DIR}/{component}-{index:06d}_{camera}.jpg" for camera in crops}
            images = {names[camera]: np.array(image, copy=True) for camera, image in crops.items()}
            geometry = dict(self._geometry) if index == 0 else None
            self._executor.submit(self._write, images, geometry).add_done_callback(_log_failure)
        return names

    def _write(self, images: dict[str, np.ndarray], geometry: dict[str, Any] | None) -> None:
        import cv2

        directory = self._run_dir / CROPS_DIR
        directory.mkdir(parents=True, exist_ok=True)
        if geometry is not None:
            (directory / GEOMETRY_FILE).write_text(json.dumps(geometry, indent=1), encoding="utf-8")
        for relative, image in images.items():
            path = self._run_dir / relative
            bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
            if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]):
                raise OSError(f"could not write {path}")

    def close(self) -> None:
        """Wait for the crops still being written."""
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True)


def _log_failure(future: Future[None]) -> None:
    """A crop that could not be written is logged; it does not fail the servo iteration that saw it."""
    error = future.exception()
    if error is not None:
        logger.warning("servo crops: %s", error)
