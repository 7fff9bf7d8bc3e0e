"""What the learning leaves share: crops, dataset, model slot and the training supervisor."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cell.backend import CellBackend, PixelWindow
from cell.cell_config import CameraConfig
from cell.crops import CropGeometry, cut_crop
from cell.dataset import CropParameters, Dataset
from cell.recipe import Recipe
from cell.servo_state import ServoState
from cell.training import TrainingSupervisor
from cell.workspace import EventLog
from models.inference import ServoModel


@dataclass
class ServoContext:
    """Built by the runner and handed to leaves in setup(servo=...); never created by a leaf."""

    recipe: Recipe
    cameras: dict[str, CameraConfig]
    crops: dict[str, CropGeometry]
    windows: dict[str, PixelWindow]
    component_dir: Path
    dataset: Dataset
    state: ServoState
    supervisor: TrainingSupervisor
    sample_rng: np.random.Generator
    events: EventLog | None = None
    model: ServoModel | None = None
    collection_enabled: bool = True
    notes: list[str] = field(default_factory=list)

    @property
    def crop_parameters(self) -> CropParameters:
        return CropParameters(self.recipe.servo.crop_size_px, self.recipe.servo.crop_span_mm)

    def capture_crops(self, backend: CellBackend) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Expose all cameras once, cut each camera's canonical crop (runs on the backend thread)."""
        frames = backend.capture(self.windows)
        crops = {name: cut_crop(frames[name], self.cameras[name], self.crops[name]) for name in self.crops}
        meta = {
            name: {"timestamp_s": round(frame.timestamp_s, 6),
                   "window": [frame.window.x0, frame.window.y0, frame.window.width, frame.window.height]}
            for name, frame in frames.items()
        }
        return crops, meta

    def event(self, name: str, **fields: Any) -> None:
        if self.events is not None:
            self.events.write(name, component=self.recipe.name, **fields)


def context_from(name: str, kwargs: dict[str, Any]) -> ServoContext:
    """The ServoContext a leaf's setup() was given."""
    context = kwargs.get("servo")
    if not isinstance(context, ServoContext):
        raise RuntimeError(f"{name}: setup() needs servo=ServoContext(...)")
    return context
