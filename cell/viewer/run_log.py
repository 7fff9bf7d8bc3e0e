"""A run directory read as it grows: the tree's structure, its ticks, the events and cycle records.

The viewer only reads the files a run writes (snapshots.jsonl, events.jsonl, crops/), so the cell's
tick loop never waits on it. Each `refresh()` reads the lines completed since the last one; a line
that is not JSON is skipped with a warning (a run killed mid-write leaves a torn last line)."""

from __future__ import annotations

import bisect
import gzip
import json
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from behaviors.snapshots import expand
from core.retention import SNAPSHOT_ARCHIVE, snapshot_file
from core.workspace import EVENTS_FILE, SNAPSHOT_FILE

logger = logging.getLogger(__name__)

_BLACKBOARD_CHECKPOINT_EVERY = 500
_FAILURE = "FAILURE"


@dataclass
class _Tail:
    """The complete lines appended to a file since the last read."""

    path: Path
    offset: int = 0
    line_number: int = 0
    skipped: list[str] = field(default_factory=list)
    inode: int | None = None

    def read(self) -> list[dict[str, Any]]:
        try:
            inode = self.path.stat().st_ino
        except FileNotFoundError:
            return []
        if self.inode is not None and inode != self.inode:  # a long run began a new file (`core.retention`)
            self.offset = self.line_number = 0
        self.inode = inode
        with gzip.open(self.path, "rb") if self.path.suffix == ".gz" else self.path.open("rb") as stream:
            stream.seek(self.offset)  # an archive is whole: read once, from its start
            data = stream.read()
        end = data.rfind(b"\n")
        if end < 0:
            return []
        self.offset += end + 1
        records = []
        for raw in data[: end + 1].splitlines():
            self.line_number += 1
            if not raw.strip():
                continue
            try:
                records.append(json.loads(raw))
            except (json.JSONDecodeError, UnicodeDecodeError):
                self.skip(f"{self.path}: line {self.line_number} is not valid JSON (skipped)")
        return records

    def torn_tail(self) -> str | None:
        """The unfinished last line, if there is one (a run still writing it, or one killed mid-write)."""
        if self.path.suffix == ".gz" or not self.path.exists() or self.path.stat().st_size <= self.offset:
            return None  # an archive is written whole
        return f"{self.path}: line {self.line_number + 1} is incomplete (the run was interrupted or is still writing it); skipped"

    def skip(self, message: str) -> None:
        self.skipped.append(message)
        logger.warning("%s", message)


class RunLog:
    """One run's ticks, events and records, refreshed from its files on demand (thread-safe)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self._archive = _Tail(run_dir / SNAPSHOT_ARCHIVE)  # read once: what it gains later was read live
        self._archive_read = False
        self._snapshots = _Tail(run_dir / SNAPSHOT_FILE)
        self._events_tail = _Tail(run_dir / EVENTS_FILE)
        self._lock = threading.Lock()
        self.structure: list[dict[str, Any]] | None = None
        self.ticks: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.records: dict[int, dict[str, Any]] = {}
        self.cycle_records: list[dict[str, Any]] = []  # every cycle_finished, in order (a board job's: each component's)
        self._cycle_ticks: dict[int, list[int]] = {}  # cycle -> [first, last] tick index
        self._tick_wall: list[float] = []
        self._checkpoints: dict[int, dict[str, dict[str, Any]]] = {}
        self.finished = False  # the run wrote `run_finished`

    @property
    def warnings(self) -> list[str]:
        return self._archive.skipped + self._snapshots.skipped + self._events_tail.skipped

    def torn_tail(self) -> str | None:
        return self._snapshots.torn_tail()

    def refresh(self) -> None:
        with self._lock:
            archived = [] if self._archive_read else self._archive.read()
            self._archive_read = True
            for record in archived + self._snapshots.read():
                if record.get("type") == "tree":
                    self.structure = record["nodes"]
                    continue
                if self.structure is None:
                    self._snapshots.skip(f"{self._snapshots.path}: a tick before the tree's structure (skipped)")
                    continue
                if len(record.get("status", "")) != len(self.structure):
                    self._snapshots.skip(f"{self._snapshots.path}: tick {record.get('tick')} does not fit the tree (skipped)")
                    continue
                index = len(self.ticks)
                self.ticks.append(record)
                self._tick_wall.append(float(record.get("wall_time_s", 0.0)))
                span = self._cycle_ticks.setdefault(int(record.get("cycle", 0)), [index, index])
                span[1] = index
            for event in self._events_tail.read():
                self.events.append(event)
                self.finished = self.finished or event.get("event") == "run_finished"
                if event.get("event") == "cycle_finished" and "index" in event:
                    record = {k: v for k, v in event.items() if k not in ("event", "wall_time")}
                    self.records[int(event["index"])] = record
                    self.cycle_records.append(record)

    # -- what the page asks for -------------------------------------------------------------
    def timeline(self, since: int = 0) -> dict[str, Any]:
        """Ticks from index `since` as [tick, cycle, root status, sim time], the cycles with their
        tick spans and outcome, and every event placed at the tick nearest to it."""
        with self._lock:
            ticks = [[t["tick"], t["cycle"], t["root_status"][0], t["sim_time_s"]] for t in self.ticks[since:]]
            cycles = []
            for cycle, (first, last) in sorted(self._cycle_ticks.items()):
                record = self.records.get(cycle)
                cycles.append({
                    "cycle": cycle, "first": first, "last": last,
                    "outcome": None if record is None else record.get("outcome"),
                    "success": None if record is None else record.get("success"),
                    "servo_used": None if record is None else record.get("servo_used"),
                    "failed_at": self._failed_tick(first, last) if record is not None and not record.get("success") else None,
                })
            started = next((e for e in self.events if e.get("event") == "run_started"), None)
            events = [{"event": e.get("event"), "tick_index": self._tick_of(e, started), "detail": _event_detail(e)}
                      for e in self.events if e.get("event") != "cycle_finished"]
            return {
                "structure": self.structure if since == 0 else None,
                "since": since,
                "ticks": ticks,
                "total": len(self.ticks),
                "cycles": cycles,
                "events": events,
                "finished": self.finished,
            }

    def snapshot(self, index: int) -> dict[str, Any]:
        """The tick at `index` in full: every node with status and feedback, the blackboard as it
        stood after that tick (each entry with the node that wrote it), and the cycle's record."""
        with self._lock:
            if self.structure is None or not 0 <= index < len(self.ticks):
                raise IndexError(f"{self.run_dir}: no tick at index {index} (the run has {len(self.ticks)})")
            compact = self.ticks[index]
            full = expand(self.structure, compact)
            full["index"] = index
            full["blackboard_state"] = self._blackboard_at(index)
            full["record"] = self.records.get(int(compact.get("cycle", -1)))
            full["components_state"] = self._components_at(index)
            return full

    def _blackboard_at(self, index: int) -> dict[str, dict[str, Any]]:
        """Checkpoint c holds the state after ticks [0, c); the rest is replayed from the nearest."""
        start = (index // _BLACKBOARD_CHECKPOINT_EVERY) * _BLACKBOARD_CHECKPOINT_EVERY
        for checkpoint in range(0, start + 1, _BLACKBOARD_CHECKPOINT_EVERY):
            if checkpoint not in self._checkpoints:
                previous = self._checkpoints.get(checkpoint - _BLACKBOARD_CHECKPOINT_EVERY, {})
                self._checkpoints[checkpoint] = self._apply(dict(previous), checkpoint - _BLACKBOARD_CHECKPOINT_EVERY, checkpoint)
        return self._apply(dict(self._checkpoints[start]), start, index + 1)

    def _apply(self, state: dict[str, dict[str, Any]], begin: int, end: int) -> dict[str, dict[str, Any]]:
        for i in range(max(0, begin), end):
            for change in self.ticks[i].get("blackboard", []):
                if change["activity"] == "UNSET":
                    state.pop(change["key"], None)
                else:
                    state[change["key"]] = {"value": change["value"], "by": change["by"], "tick": self.ticks[i]["tick"]}
        return state

    def _components_at(self, index: int) -> dict[str, Any] | None:
        for i in range(index, -1, -1):
            if "components" in self.ticks[i]:
                return self.ticks[i]["components"]
        return None

    def _failed_tick(self, first: int, last: int) -> int:
        for i in range(first, last + 1):
            if self.ticks[i]["root_status"] == _FAILURE:
                return i
        return last

    def _tick_of(self, event: dict[str, Any], started: dict[str, Any] | None) -> int | None:
        """The first tick at or after the event (events carry wall-clock time, ticks the time since
        the run started, which `started`, the `run_started` event, marks)."""
        if started is None or not self._tick_wall or "wall_time" not in event:
            return None
        since_start = float(event["wall_time"]) - float(started["wall_time"])
        return min(bisect.bisect_left(self._tick_wall, since_start), len(self._tick_wall) - 1)


def _event_detail(event: dict[str, Any]) -> str:
    skip = {"event", "wall_time", "run_dir"}
    parts = []
    for key, value in event.items():
        if key in skip or isinstance(value, dict | list):
            continue
        parts.append(f"{key}={value:.4g}" if isinstance(value, float) else f"{key}={value}")
    return ", ".join(parts)


def is_run_dir(path: Path) -> bool:
    return snapshot_file(path) is not None or (path / EVENTS_FILE).exists()
