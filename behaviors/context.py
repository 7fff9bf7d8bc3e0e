"""What the learning leaves share for one component: crops, dataset, servoing state, model, trainer.

The context is the one source of truth of the component's servoing: whether it is on is derived
from the persisted state and the loaded model together, and every change goes through a method
here (the runner records `status()` in the snapshots whenever it changes)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees

from core.backend import CellBackend, PixelWindow
from core.cell_config import CameraConfig
from core.crop_log import CropLog
from core.crops import CropGeometry, cut_crop
from core.dataset import CropParameters, Dataset
from core.predictor import ModelLoader, Predictor
from core.recipe import Recipe
from core.servo_state import (
    FINAL,
    GateDecision,
    ServoState,
    disable_for_drift,
    make_final,
    servoing_with_prior,
    wants_extension,
    withdraw_provisional,
)
from core.tracking import Tracker
from core.training import Trainer
from core.training_queue import TrainingQueue
from core.workspace import EventLog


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
    trainer: Trainer
    load_model: ModelLoader
    sample_rng: np.random.Generator
    events: EventLog | None = None
    training_queue: TrainingQueue = field(default_factory=TrainingQueue)  # shared by a board job's components
    predictor: Predictor | None = None
    collection_enabled: bool = True
    crop_log: CropLog | None = None  # keeps what each servo iteration saw, for the run's viewer
    tracker: Tracker | None = None  # MLflow, where the cell config names a tracking URI
    notes: list[str] = field(default_factory=list)
    use_prior: bool = False  # may servo with the workspace's prior while it has no model of its own (the cell's learning.prior)

    @property
    def crop_parameters(self) -> CropParameters:
        return CropParameters.of(self.recipe)

    @property
    def servoing(self) -> bool:
        return self.state.enabled and self.predictor is not None

    @property
    def final(self) -> bool:
        """Servoing with a model that passed the final threshold (not a provisional one)."""
        return self.servoing and self.state.stage == FINAL

    @property
    def configured(self) -> bool:
        """Final, and with every network the recipe's ensemble asks for (or its extension tried)."""
        return self.final and not wants_extension(self.state, self.recipe)

    @property
    def collected(self) -> int:
        return len(self.dataset.insertion_ids()) if self.collection_enabled else 0

    @property
    def required(self) -> int:
        return self.state.required_insertions if self.collection_enabled else 0

    @property
    def needs_data(self) -> bool:
        return self.collected < self.required

    def status(self) -> dict[str, Any]:
        """The component's learning state, as the snapshots record it."""
        return {
            "servoing": self.servoing,
            "stage": self.state.stage if self.servoing else None,
            "model": self.state.model,
            "val_rmse_mm": self.state.val_rmse_mm,
            "insertions": self.collected,
            "required": self.required,
            "training": self.trainer.running,
            "queued_for_training": self.training_queue.position(self.recipe.name),
            "relearning_from": self.state.validation_from,
            "prior": self.state.prior["version"] if self.state.prior is not None and servoing_with_prior(self.state) else None,
        }

    def apply(self, decision: GateDecision) -> None:
        """A finished training's verdict (from `core.servo_state.judge_training`)."""
        if decision.outcome in ("enabled", "provisional", "extended"):
            self.predictor = decision.predictor

    def take_registrations(self) -> None:
        """The registry's numbers for models switched on, kept where they name the model in use."""
        if self.tracker is None:
            return
        for registration in self.tracker.registrations(self.recipe.name):
            in_use = self.state.model is not None and (self.component_dir / self.state.model).parent == registration.model_dir
            self.event("model_registered", registered_model=registration.name, version=registration.version,
                       alias=registration.alias, model_dir=str(registration.model_dir), in_use=in_use)
            if in_use:
                self.state.registered = registration.as_dict()
                self.state.save(self.component_dir)

    def disable_for_drift(self, verdict: dict[str, Any]) -> None:
        """Servoing off, more data and a model validated on it (the state is saved)."""
        disable_for_drift(self.state, len(self.dataset.insertion_ids()), self.recipe.monitor.recollect_insertions, verdict)
        self.predictor = None
        self.state.save(self.component_dir)

    def withdraw_provisional(self, verdict: dict[str, Any]) -> None:
        """Servoing off until the next training (the state is saved)."""
        withdraw_provisional(self.state, verdict)
        self.predictor = None
        self.state.save(self.component_dir)

    def confirm_final(self, figures: dict[str, Any], evidence: str) -> None:
        """The provisional model in use becomes final on what was learnt of it since it trained (the
        state is saved; `evidence` is what the registry records)."""
        make_final(self.state, figures)
        self.state.save(self.component_dir)
        model_dir = None if self.state.model is None else (self.component_dir / self.state.model).parent
        if self.tracker is not None and model_dir is not None:
            self.tracker.switched_on(self.recipe.name, model_dir, FINAL, evidence, figures)
        self.event("servo_confirmed", insertions=self.collected, model_dir=None if model_dir is None else str(model_dir),
                   evidence=evidence, **figures)

    def capture_crops(self, backend: CellBackend, settle_to_mm: float | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any], float]:
        """Expose all cameras once (at rest, after the vibration has decayed below `settle_to_mm`, or
        the cell's own figure) and cut each camera's canonical crop (runs on the backend thread).
        Returns the crops, each frame's capture metadata and the wall time the cutting took, which is
        charged to the cell's clock."""
        frames = backend.capture(self.windows, settle_to_mm)
        started = time.perf_counter()
        crops = {name: cut_crop(frames[name], self.cameras[name], self.crops[name]) for name in self.crops}
        cut_s = time.perf_counter() - started
        backend.account_compute(cut_s)
        meta = {
            name: {"timestamp_s": frame.timestamp_s, "received_s": frame.received_s, "mid_exposure_s": frame.mid_exposure_s,
                   "exposure_s": frame.exposure_s,
                   "window": [frame.window.x0, frame.window.y0, frame.window.width, frame.window.height]}
            for name, frame in frames.items()
        }
        return crops, meta, cut_s

    def event(self, name: str, **fields: Any) -> None:
        if self.events is not None:
            self.events.write(name, component=self.recipe.name, **fields)


def context_from(name: str, kwargs: dict[str, Any]) -> ServoContext:
    """The ServoContext a leaf's setup() was given."""
    context = kwargs.get("servo")
    if not isinstance(context, ServoContext):
        raise RuntimeError(f"{name}: setup() needs servo=ServoContext(...)")
    return context


class LearningLeaf(py_trees.behaviour.Behaviour):
    """A leaf that reads or changes a component's learning through the ServoContext it was set up with."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._context: ServoContext | None = None

    def setup(self, **kwargs: Any) -> None:
        self._context = context_from(self.name, kwargs)

    @property
    def context(self) -> ServoContext:
        if self._context is None:
            raise RuntimeError(f"{self.name}: setup(servo=...) was not called")
        return self._context
