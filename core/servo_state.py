"""Per-component servoing state on disk: survives restarts, so a trained model is used at once."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from core.errors import ModelError
from core.predictor import ModelLoader, Predictor
from core.recipe import Recipe
from core.training import CHECKPOINT, TrainingOutcome
from core.workspace import write_json_atomic

logger = logging.getLogger(__name__)

STATE_FILE = "servo.json"


@dataclass
class ServoState:
    enabled: bool = False
    model: str | None = None  # path relative to the component directory
    val_rmse_mm: float | None = None
    required_insertions: int = 0
    trained_on_insertions: int = 0
    last_training_failed_at: int | None = None  # dataset size when training last crashed
    validation_from: int | None = None  # after drift: validate on insertions from this id on (the new ones)
    monitor: list[dict[str, Any]] = field(default_factory=list)  # the drift monitor's recent observations
    monitor_verdict: dict[str, Any] | None = None
    history: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def load(cls, component_dir: Path, default_required: int) -> ServoState:
        path = component_dir / STATE_FILE
        if not path.is_file():
            return cls(required_insertions=default_required)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            state = cls(**data)
        except (OSError, json.JSONDecodeError, TypeError) as exc:
            raise ValueError(f"{path}: unreadable servo state ({exc}); move it aside to start over") from None
        state.required_insertions = max(state.required_insertions, default_required)
        return state

    def save(self, component_dir: Path) -> None:
        write_json_atomic(component_dir / STATE_FILE, asdict(self))


def _apply_training_result(
    state: ServoState, component_dir: Path, insertions: int, val_rmse_mm: float, threshold_mm: float,
    more_insertions: int, checkpoint: Path,
) -> str:
    """The gate's decision on a finished training: 'enabled' or 'more_data'. Updates `state`."""
    state.trained_on_insertions = insertions
    entry = {"insertions": insertions, "val_rmse_mm": val_rmse_mm, "threshold_mm": threshold_mm, "model": str(checkpoint)}
    if val_rmse_mm <= threshold_mm:
        state.enabled = True
        state.val_rmse_mm = val_rmse_mm
        state.model = str(checkpoint.relative_to(component_dir))
        state.validation_from = None
        state.monitor, state.monitor_verdict = [], None
        state.history.append({"event": "servo_enabled", **entry})
        return "enabled"
    state.required_insertions = insertions + more_insertions
    state.history.append({"event": "more_data_requested", "required": state.required_insertions, **entry})
    return "more_data"


def disable_for_drift(state: ServoState, insertions: int, recollect: int, verdict: dict[str, Any]) -> None:
    """Servoing off; collect `recollect` more insertions; validate the next model on those alone."""
    state.enabled = False
    state.required_insertions = insertions + recollect
    state.validation_from = insertions
    state.monitor_verdict = verdict
    state.monitor = []
    state.history.append({"event": "drift_detected", "insertions": insertions, "required": state.required_insertions,
                          "model": state.model, **verdict})


@dataclass(frozen=True)
class GateDecision:
    """What became of a finished training: servoing on (with the loaded model), more data needed,
    the model refused when loaded, or the training itself failed."""

    outcome: Literal["enabled", "more_data", "rejected", "failed"]
    insertions: int
    message: str
    predictor: Predictor | None = None
    figures: dict[str, Any] = field(default_factory=dict)


def judge_training(
    state: ServoState, component_dir: Path, recipe: Recipe, insertions: int, outcome: TrainingOutcome,
    load_model: ModelLoader,
) -> GateDecision:
    """The one place that turns a training result into servoing on or off; updates and saves `state`."""
    if not outcome.ok or outcome.metrics is None:
        state.last_training_failed_at = insertions
        state.history.append({"event": "training_failed", "insertions": insertions, "message": outcome.message})
        state.save(component_dir)
        return GateDecision("failed", insertions, outcome.message)
    rmse = float(outcome.metrics["val_rmse_mm"])
    threshold = recipe.training.rmse_threshold_mm
    checkpoint = outcome.model_dir / CHECKPOINT
    figures = {"insertions": insertions, "val_rmse_mm": rmse, "threshold_mm": threshold, "model_dir": str(outcome.model_dir)}
    predictor = None
    if rmse <= threshold:
        try:
            predictor = load_model(checkpoint, recipe)
        except ModelError as exc:
            state.last_training_failed_at = insertions
            state.history.append({"event": "model_rejected", "message": str(exc), **figures})
            state.save(component_dir)
            return GateDecision("rejected", insertions, str(exc), figures=figures)
    decision = _apply_training_result(
        state, component_dir, insertions, rmse, threshold, recipe.collection.more_insertions, checkpoint
    )
    state.save(component_dir)
    if decision == "enabled":
        return GateDecision("enabled", insertions, f"validation RMSE {rmse:.4f} mm <= {threshold} mm", predictor, figures)
    return GateDecision(
        "more_data", insertions,
        f"validation RMSE {rmse:.4f} mm > {threshold} mm: collecting up to {state.required_insertions} insertions",
        figures=figures,
    )
