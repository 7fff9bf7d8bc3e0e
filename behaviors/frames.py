"""Capture both cameras around the nominal hole and save the frames (for people to look at)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction
from core.backend import CellBackend, Frame, PixelWindow


class RecordFrames(BackendAction):
    """Writes one PNG per camera into `directory_for()`; the directory is chosen per cycle."""

    default_phase = "record"

    def __init__(self, name: str, windows: Mapping[str, PixelWindow], directory_for: Callable[[], Path]) -> None:
        super().__init__(name)
        self._windows = dict(windows)
        self._directory_for = directory_for
        self.running_message = "capturing"
        self.blackboard.register_key(keys.FRAMES_SAVED, access=Access.WRITE)

    def job(self) -> Callable[[CellBackend], Any]:
        windows = self._windows
        return lambda backend: backend.capture(windows)

    def finish(self, result: dict[str, Frame]) -> Status:
        import cv2

        directory = self._directory_for()
        directory.mkdir(parents=True, exist_ok=True)
        saved = []
        for name, frame in result.items():
            path = directory / f"{name}.png"
            if not cv2.imwrite(str(path), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)):
                self.fail(f"{self.name}: could not write {path}")
                return Status.FAILURE
            saved.append(str(path))
        self.blackboard.set(keys.FRAMES_SAVED, saved)
        self.feedback_message = f"saved {len(saved)} frames"
        return Status.SUCCESS
