"""An experiment tracker and model registry as the cell sees it (MLflow behind `cell.fleet`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


@dataclass(frozen=True)
class Registration:
    """A model the gate switched on, as the registry numbered it."""

    component: str
    model_dir: Path
    name: str
    version: str
    alias: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version, "alias": self.alias, "model_dir": str(self.model_dir)}


class Tracker(Protocol):
    """Never blocks the caller: every call queues work; results come back through `registrations`."""

    def training_finished(self, component: str, model_dir: Path, insertions: int) -> None:
        """Log the finished training in `model_dir` (parameters, per-epoch metrics, the model)."""
        ...

    def switched_on(self, component: str, model_dir: Path, stage: str, reason: str, figures: dict[str, Any]) -> None:
        """Register the model in `model_dir` as the component's next version and point the alias at it."""
        ...

    def registrations(self, component: str) -> list[Registration]:
        """The registrations of `component` finished since the last call."""
        ...

    def close(self, timeout_s: float) -> None:
        """Finish what is queued (at most `timeout_s`); later calls are refused."""
        ...
