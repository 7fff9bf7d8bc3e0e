"""`cell status`: what a workspace says about each component, from its files alone."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.retention import MB, directory_bytes
from core.workspace import DATASET_DIR, MODELS_DIR, RUNS_DIR, SERVO_STATE_FILE, current_writer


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
    registered: dict[str, Any] | None = None
    disk_mb: dict[str, float] | None = None  # runs, dataset, models

    @property
    def registry(self) -> str:
        """The model in use as the registry numbers it: `<name> v<N> @<alias>`."""
        if not self.registered:
            return "-"
        text = f"{self.registered['name']} v{self.registered['version']}"
        return f"{text} @{self.registered['alias']}" if self.servoing.startswith("on") else f"{text} (not in use)"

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
            self.registry, "-" if self.val_rmse_mm is None else f"{self.val_rmse_mm:.4f} mm", monitor, last, self.disk(),
            self.writer or "-",
        ]

    def disk(self) -> str:
        if not self.disk_mb:
            return "-"
        return ", ".join(f"{part} {size:.0f} MB" if size >= 1 else f"{part} {size:.1f} MB" for part, size in self.disk_mb.items())


def component_status(component_dir: Path) -> ComponentStatus:
    state_path = component_dir / SERVO_STATE_FILE
    state: dict[str, Any] = {}
    if state_path.is_file():
        try:
            state = json.loads(state_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            state = {"history": [{"event": f"unreadable servo.json ({exc})"}]}
    insertions_dir = component_dir / DATASET_DIR / "insertions"
    count = sum(1 for path in insertions_dir.iterdir() if path.is_dir() and path.name.isdigit()) if insertions_dir.is_dir() else 0
    prior = state.get("prior") or {}
    if state.get("enabled") and prior and state.get("model") == prior.get("model"):
        servoing = f"on (with the prior v{prior.get('version')}: collecting, training its own)"
    elif state.get("enabled"):
        servoing = "on (provisional: collecting, retraining)" if state.get("stage") == "provisional" else "on"
    elif state.get("validation_from") is not None:
        servoing = "off: re-learning after drift"
    elif (state.get("history") or [{}])[-1].get("event") == "provisional_withdrawn":
        servoing = "off: provisional model withdrawn, until the next training"
    elif state.get("model"):
        servoing = "off"
    else:
        servoing = "off: collecting" if count < int(state.get("required_insertions", 0) or 0) else "off"
    history = state.get("history") or []
    return ComponentStatus(
        name=component_dir.name, servoing=servoing, insertions=count, required=int(state.get("required_insertions", 0) or 0),
        model=state.get("model"), val_rmse_mm=state.get("val_rmse_mm"), monitor=state.get("monitor_verdict"),
        last_event=history[-1] if history else None, writer=current_writer(component_dir), registered=state.get("registered"),
        disk_mb={part: directory_bytes(component_dir / directory) / MB
                 for part, directory in (("runs", RUNS_DIR), ("data", DATASET_DIR), ("models", MODELS_DIR))},
    )


@dataclass(frozen=True)
class JobStatus:
    name: str
    state: str
    boards: str
    board_time: str
    servoed: str
    run_dir: str
    writer: str | None = None

    def cells(self) -> list[str]:
        return [self.name, self.state, self.boards, self.board_time, self.servoed, self.run_dir, self.writer or "-"]


def job_status(job_dir: Path) -> JobStatus:
    """A board job as its latest run left it: done, running, interrupted (resumable) or stopped."""
    from cell.running.board_records import latest_job_run

    writer = current_writer(job_dir)
    try:
        progress = latest_job_run(job_dir)
    except ValueError as exc:
        return JobStatus(job_dir.name, f"unreadable: {exc}", "-", "-", "-", "-", writer)
    summary = progress.previous
    if progress.run_dir is None:
        return JobStatus(job_dir.name, "no runs", "-", "-", "-", "-", writer)
    if writer is not None:
        state = "running"
    elif progress.complete:
        state = "done"
    elif summary.get("fault") or summary.get("stopped_by_policy") == "stop_job" or any(
            b.get("stopped") == "stop_job" for b in summary.get("boards", [])):  # "boards": a run from before the event log held them
        state = f"stopped: {summary.get('fault') or 'a component failed for good'} (resumable)"
    else:
        state = "interrupted (resumable)"
    in_progress = summary.get("board_in_progress")
    boards = f"{progress.boards_done}/{summary.get('boards_requested', '?')}"
    if in_progress:
        placed = [n for n, e in in_progress.get("components", {}).items() if e.get("outcome") in ("inserted", "already_on_board")]
        boards += f", board {in_progress['board']} has {', '.join(placed) or 'nothing'}"
    aggregate = summary.get("board_aggregate") or {}
    first, last = aggregate.get("first_boards_mean_time_s"), aggregate.get("last_boards_mean_time_s")
    board_time = "-" if first is None else f"first {aggregate['compared_boards']}: {first:.1f} s, last: {last:.1f} s"
    last_board = summary.get("last_board") or (summary.get("boards") or [{}])[-1]
    servoed = ", ".join(last_board.get("servoed", [])) or "-"
    return JobStatus(job_dir.name, state, boards, board_time, servoed, progress.run_dir.name, writer)
