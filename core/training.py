"""Training as the cell sees it: the job's configuration, its outcome and who runs it."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from pydantic import BaseModel, ConfigDict, model_validator

from core.dataset import CropParameters
from core.process import die_with_parent
from core.recipe import Recipe, Training
from core.workspace import CHECKPOINT_FILE, METRICS_FILE

CHECKPOINT = CHECKPOINT_FILE
METRICS = METRICS_FILE
TRAINING_FAILED = 2  # a training process's exit code when its data or warm start was at fault
EXECUTOR_UNAVAILABLE = 4  # ... when the machines it was to run on could not be reached or went away
DRIVER_ERROR = "driver_error.json"  # where a training run elsewhere says why it failed


class TrainConfig(BaseModel):
    """Everything a training job needs besides the dataset (sent to the training process as JSON):
    the recipe's training section and crops as they are, and what this job adds to them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    component: str
    recipe_hash: str
    crop: CropParameters
    training: Training  # the recipe's, with this job's changes (`adjusted`)
    init_from: str | None = None  # a checkpoint of the same network to start from (warm start), else from scratch
    extend_from: str | None = None  # a model whose networks stay as the ensemble's first; only the others are trained
    validation_from: int | None = None  # hold out the insertions from here on (after drift), else the last ones
    threads: int = 2
    augment: bool = True

    @model_validator(mode="after")
    def _one_start(self) -> TrainConfig:
        if self.init_from is not None and self.extend_from is not None:
            raise ValueError("a training starts from a model (init_from) or extends one (extend_from), not both")
        return self

    def adjusted(self, **changes: Any) -> TrainConfig:
        """This job with `changes`: to its own fields, or to the training's (validated as the recipe's are)."""
        own = {key: value for key, value in changes.items() if key in TrainConfig.model_fields}
        training = {key: value for key, value in changes.items() if key not in own}
        if training:
            own["training"] = Training.model_validate({**self.training.model_dump(), **training})
        return TrainConfig.model_validate({**self.model_dump(), **own})


def train_config_for(recipe: Recipe, validation_from: int | None = None, validation_insertions: int | None = None) -> TrainConfig:
    config = TrainConfig(component=recipe.name, recipe_hash=recipe.appearance_hash(), crop=CropParameters.of(recipe),
                         training=recipe.training, validation_from=validation_from)
    return config if validation_insertions is None else config.adjusted(validation_insertions=validation_insertions)


@dataclass(frozen=True)
class TrainingOutcome:
    ok: bool
    model_dir: Path
    metrics: dict[str, Any] | None
    message: str
    executor_unavailable: bool = False  # nothing wrong with the data: the training had nowhere to run


def add_training_job_arguments(parser: argparse.ArgumentParser) -> None:
    """What every training process is started with (`cell.running.training.TrainingSupervisor` passes them)."""
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", type=str, required=True, help="TrainConfig as JSON")
    parser.add_argument("--parent-pid", type=int, default=None, help="end when this process ends")


def training_job_config(args: argparse.Namespace) -> TrainConfig | None:
    """The job's configuration, once this process is tied to the one that started it (None, said on
    stderr, when that one has already ended)."""
    if args.parent_pid is not None and not die_with_parent(args.parent_pid):
        print("error: the process that started this training has already ended", file=sys.stderr, flush=True)
        return None
    return TrainConfig.model_validate_json(args.config)


class Trainer(Protocol):
    """Runs one component's training in the background; polled without blocking."""

    @property
    def running(self) -> bool: ...

    @property
    def started_on_insertions(self) -> int: ...

    def start(self, config: TrainConfig, insertions: int) -> Path:
        """Start training on the dataset as it is now; returns the model directory."""
        ...

    def poll(self) -> TrainingOutcome | None:
        """None while training runs (or none was started); the outcome once, when it has ended."""
        ...

    def unavailable(self) -> str | None:
        """Why no training can start now (its executor was lost a moment ago), or None."""
        ...

    def stop(self) -> None: ...
