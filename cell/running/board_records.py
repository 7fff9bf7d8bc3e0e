"""What a board job leaves in its summary.json (the last board's record, the boards' and each
component's aggregates; every record is in its event log), and where an interrupted job stands (for
`cell run JOB` to resume it and `cell status` to show it)."""

from __future__ import annotations

import json
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.workspace import EVENTS_FILE, RUNS_DIR, SUMMARY_FILE, read_event_log

SUMMARY = SUMMARY_FILE
COMPARED_BOARDS = 5


def component_entry(record: dict[str, Any]) -> dict[str, Any]:
    """A component's line in a board record, from its cycle record."""
    return {
        "outcome": record["outcome"], "time_s": record["time_s"], "cycle_time_s": record["cycle_time_s"],
        "servoed": record["servo_used"], "attempts": record["attempts"],
        "collected": record["collected_insertion"] is not None,
    }


def board_record(index: int, time_s: float, components: dict[str, dict[str, Any]], order: list[str], stopped: str | None) -> dict[str, Any]:
    entries = {name: components.get(name, {"outcome": "not_attempted"}) for name in order}
    placed = [name for name, entry in entries.items() if entry["outcome"] in ("inserted", "already_on_board")]
    return {
        "board": index,
        "time_s": round(time_s, 4),
        "complete": len(placed) == len(order),
        "stopped": stopped,
        "servoed": [name for name, entry in entries.items() if entry.get("servoed")],
        "rejects": sum(1 for entry in entries.values() if entry["outcome"] == "rejected"),
        "components": entries,
    }


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 3) if values else None


def _logged(run_dir: Path, event_name: str) -> list[dict[str, Any]]:
    """A run's events of one kind, without the event log's own fields."""
    events = run_dir / EVENTS_FILE
    return [{k: v for k, v in event.items() if k not in ("event", "wall_time")}
            for event in (read_event_log(events) if events.is_file() else []) if event.get("event") == event_name]


def job_cycle_records(run_dir: Path) -> dict[str, list[dict[str, Any]]]:
    """A board job's cycle records per component, from its event log (the summary holds only their
    aggregate, so a job of days does not rewrite every record after every cycle)."""
    records: dict[str, list[dict[str, Any]]] = {}
    for event in _logged(run_dir, "cycle_finished"):
        if "component" in event:
            records.setdefault(event.pop("component"), []).append(event)
    return records


class RunningBoardAggregate:
    """Board cycle time overall and of the first and last boards (the learning shows as the
    difference), of the boards added so far, holding two numbers a board, not the records (those
    are the event log's `board_finished` events)."""

    def __init__(self) -> None:
        self._times, self._servoed = array("d"), array("i")
        self._complete = self._rejects = 0

    def add(self, board: dict[str, Any]) -> None:
        self._times.append(board["time_s"])
        self._servoed.append(len(board["servoed"]))
        self._complete += bool(board["complete"])
        self._rejects += board["rejects"]

    def __len__(self) -> int:
        return len(self._times)

    def result(self) -> dict[str, Any]:
        times = list(self._times)
        n = min(COMPARED_BOARDS, len(times))
        return {
            "boards": len(times),
            "complete_boards": self._complete,
            "rejects": self._rejects,
            "mean_board_time_s": _mean(times),
            "compared_boards": n,
            "first_boards_mean_time_s": _mean(times[:n]),
            "last_boards_mean_time_s": _mean(times[-n:]) if n else None,
            "servoed_per_board": list(self._servoed),
        }


def job_board_records(run_dir: Path) -> list[dict[str, Any]]:
    """A board job's board records, from its event log (the summary holds the last and the aggregate)."""
    return _logged(run_dir, "board_finished")


@dataclass(frozen=True)
class JobProgress:
    """Where the job's latest run left off."""

    run_dir: Path | None = None
    boards_done: int = 0
    complete: bool = True
    board_in_progress: dict[str, Any] | None = None  # the interrupted board: its index and finished components
    previous: dict[str, Any] = field(default_factory=dict)  # that run's summary

    @property
    def resumable(self) -> bool:
        return self.run_dir is not None and not self.complete


def latest_job_run(job_dir: Path) -> JobProgress:
    runs = job_dir / RUNS_DIR
    candidates = sorted((path for path in runs.iterdir() if (path / SUMMARY).is_file()), key=lambda p: p.stat().st_mtime) if runs.is_dir() else []
    if not candidates:
        return JobProgress()
    run_dir = candidates[-1]
    try:
        summary = json.loads((run_dir / SUMMARY).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{run_dir / SUMMARY}: unreadable ({exc}); move the run directory aside to start the job over") from None
    done = int(summary.get("first_board", 0)) + int(summary.get("boards_recorded", len(summary.get("boards", []))))
    return JobProgress(run_dir, done, bool(summary.get("complete")), summary.get("board_in_progress"), summary)
