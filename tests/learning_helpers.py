"""Stand-ins for what the learning leaves are given (a trainer, a model) and a context to give them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from behaviors.context import ServoContext
from core.cell_config import load_cell_config
from core.crops import servo_views
from core.dataset import Dataset
from core.servo_state import ServoState
from core.training import TrainConfig, TrainingOutcome
from tests.conftest import SIM_CELL


class ScriptedSupervisor:
    """Stands in for the training process: start() records, poll() returns the scripted outcome."""

    def __init__(self) -> None:
        self.running = False
        self.started: list[int] = []
        self.configs: list[TrainConfig] = []
        self.started_on_insertions = 0
        self.outcome: TrainingOutcome | None = None

    def start(self, config: TrainConfig, insertions: int) -> Path:
        if self.running:
            raise RuntimeError("training is already running")  # as the real supervisor refuses
        self.running, self.started_on_insertions = True, insertions
        self.started.append(insertions)
        self.configs.append(config)
        return Path("/nonexistent")

    def poll(self) -> TrainingOutcome | None:
        if self.running and self.outcome is not None:
            self.running = False
            outcome, self.outcome = self.outcome, None
            return outcome
        return None

    def stop(self) -> None:
        self.running = False

    def unavailable(self) -> str | None:
        return None


def refuse_every_model(checkpoint: Path, recipe: Any) -> Any:
    raise AssertionError(f"no model should be loaded in this test ({checkpoint})")


def add_insertions(context: ServoContext, count: int) -> None:
    """Committed insertions as the dataset lists them (empty: the gate only counts them)."""
    for insertion in range(count):
        (context.dataset.insertions_dir / f"{insertion:06d}").mkdir(parents=True, exist_ok=True)
    context.dataset.forget_listing()


def make_context(tmp_path: Path, recipe: Any, plan: Any, trainer: Any = None, model: Any = None,
                 load_model: Any = refuse_every_model) -> ServoContext:
    views = servo_views(load_cell_config(SIM_CELL), recipe, plan)
    state = ServoState(required_insertions=recipe.collection.insertions, enabled=model is not None)
    return ServoContext(
        recipe=recipe, cameras=views.cameras, crops=views.crops, windows=views.windows,
        component_dir=tmp_path, dataset=Dataset(tmp_path / "dataset").open(), state=state,
        trainer=trainer or ScriptedSupervisor(), load_model=load_model, sample_rng=np.random.default_rng(0), predictor=model,
    )


class FixedModel:
    """A model that always sees the same error: stands in for a trained network."""

    def __init__(self, y: float) -> None:
        self.y = y
        self.path = Path("fixed")
        self.metadata: dict[str, Any] = {}

    def predict(self, crops: list[np.ndarray]) -> np.ndarray:
        return np.full(len(crops), self.y)




def add_labelled_insertions(context: ServoContext, biases_mm: list[tuple[float, float]], scatter_mm: float, samples: int = 20,
                            seed: int = 0) -> list[int]:
    """Committed insertions with crops and labels: a model that predicts y = 0 errs on each camera
    view by its (left, right) bias plus a per-sample scatter (mm). Returns their ids."""
    from core.dataset import CropParameters

    crop = CropParameters.of(context.recipe)
    rng = np.random.default_rng(seed)
    blank = np.zeros((crop.size_px, crop.size_px, 3), dtype=np.uint8)
    ids = []
    for left, right in biases_mm:
        pending = context.dataset.begin({"crop": crop.as_dict()})
        for sample in range(samples):
            for camera, bias in zip(context.crops, (left, right), strict=False):
                error = bias + rng.normal(0.0, scatter_mm)
                pending.add(sample, camera, blank, -error / crop.span_mm, -error, np.zeros(3), {})
        pending.commit()
        ids.append(pending.insertion)
    return ids
