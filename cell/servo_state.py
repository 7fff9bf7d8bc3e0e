"""Per-component servoing state on disk: survives restarts, so a trained model is used at once."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cell.workspace import write_json_atomic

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


def apply_training_result(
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
