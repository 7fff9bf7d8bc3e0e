"""`cell status`: what a workspace says about each component, from its files alone."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.workspace import current_writer


@dataclass(frozen=True)
class ComponentStatus:
    name: str
    servoing: str
    insertions: int
    required: int
    model: str | None
    val_rmse_mm: float | None
    monitor: dict[str, Any] | None
    last_event: dict[str, Any] | None
    writer: str | None = None

    def cells(self) -> list[str]:
        monitor = "-"
        if self.monitor:
            rate = self.monitor.get("first_point_rate")
            offset = self.monitor.get("mean_offset_mm")
            monitor = (
                f"{self.monitor['observations']} servoed: first point "
                f"{'-' if rate is None else f'{rate:.0%}'} (expected {self.monitor['expected_first_point_rate']:.0%}), "
                f"mean offset {'-' if offset is None else f'{offset:.3f}'} mm"
            )
        last = "-"
        if self.last_event:
            last = f"{self.last_event.get('event')} at {self.last_event.get('insertions')} insertions"
        return [
            self.name, self.servoing, f"{self.insertions}/{self.required}", Path(self.model).parent.name if self.model else "-",
            "-" if self.val_rmse_mm is None else f"{self.val_rmse_mm:.4f} mm", monitor, last, self.writer or "-",
        ]


def component_status(component_dir: Path) -> ComponentStatus:
    state_path = component_dir / "servo.json"
    state: dict[str, Any] = {}
    if state_path.is_file():
        try:
            state = json.loads(state_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            state = {"history": [{"event": f"unreadable servo.json ({exc})"}]}
    insertions_dir = component_dir / "dataset" / "insertions"
    count = sum(1 for path in insertions_dir.iterdir() if path.is_dir() and path.name.isdigit()) if insertions_dir.is_dir() else 0
    if state.get("enabled"):
        servoing = "on"
    elif state.get("validation_from") is not None:
        servoing = "off: re-learning after drift"
    elif state.get("model"):
        servoing = "off"
    else:
        servoing = "off: collecting" if count < int(state.get("required_insertions", 0) or 0) else "off"
    history = state.get("history") or []
    return ComponentStatus(
        name=component_dir.name, servoing=servoing, insertions=count, required=int(state.get("required_insertions", 0) or 0),
        model=state.get("model"), val_rmse_mm=state.get("val_rmse_mm"), monitor=state.get("monitor_verdict"),
        last_event=history[-1] if history else None, writer=current_writer(component_dir),
    )
