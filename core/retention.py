"""What a cell keeps of its runs, so that a week of boards fits its disk.

The newest runs of each component and job stay whole. An older run is archived: its tree snapshots
keep the ticks of every cycle that failed (or whose learning did) and of a sample of the others,
gzipped (`snapshots.jsonl.gz`); its crops and frames keep those of the same cycles. Its summary and
event log are never touched: every record, every decision stays. Where the runs still use more than
the cell's budget, the oldest runs lose their snapshots, crops and frames altogether, oldest first,
and `retention.json` in each run says what was dropped. Datasets and models are never touched.

A run that goes on for days is archived as it runs: every `records.rotate_every_cycles` cycles (a
job's: boards) its snapshot file is closed, the kept ticks of its cycles appended to the run's archive
(a gzip file of one member per part) and the crops and frames of the cycles it drops removed, so a
running run holds at most that many cycles whole.

A tick's `components` entry is written only when the learning state changed; an archive carries the
latest one into the first tick it keeps after a span it dropped, so every kept tick still knows it."""

from __future__ import annotations

import gzip
import json
import logging
import os
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import DiskSpaceError
from core.workspace import CROPS_DIR, EVENTS_FILE, FRAMES_DIR, SNAPSHOT_FILE, write_json_atomic

logger = logging.getLogger(__name__)

SNAPSHOT_ARCHIVE = SNAPSHOT_FILE + ".gz"
RETENTION_FILE = "retention.json"
MB = 1024 * 1024


@dataclass(frozen=True)
class RetentionPolicy:
    keep_full_runs: int  # per component or job, the newest ones
    sample_every_cycles: int  # of an archived run's cycles that went well, every n-th keeps its ticks and crops
    budget_mb: float | None  # the runs of one component or job; None: no budget
    rotate_every_cycles: int | None = None  # a running run's snapshots archived after so many cycles; None: at its end


@dataclass(frozen=True)
class RetentionReport:
    archived: list[Path]
    dropped: list[Path]
    used_mb: float
    over_budget: str | None  # the warning, where the runs kept whole alone exceed the budget


def directory_bytes(path: Path) -> int:
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            try:
                total += (Path(root) / name).stat().st_size
            except OSError:
                continue  # removed meanwhile
    return total


def snapshot_file(run_dir: Path) -> Path | None:
    """The run's snapshots as written, or as archived (None: neither)."""
    for name in (SNAPSHOT_FILE, SNAPSHOT_ARCHIVE):
        if (run_dir / name).is_file():
            return run_dir / name
    return None


def snapshot_files(run_dir: Path) -> list[Path]:
    """Every file of the run's snapshots in the order they were written: the archive (the cycles a
    long run or its archiving already thinned), then the file still being written."""
    return [run_dir / name for name in (SNAPSHOT_ARCHIVE, SNAPSHOT_FILE) if (run_dir / name).is_file()]


def open_snapshots(path: Path) -> Any:
    """A text stream of a snapshot file, archived or not."""
    return gzip.open(path, "rt", encoding="utf-8") if path.suffix == ".gz" else path.open(encoding="utf-8")


def _records(run_dir: Path) -> Iterator[dict[str, Any]]:
    path = run_dir / EVENTS_FILE
    if not path.is_file():
        return
    with path.open(encoding="utf-8") as stream:
        for line in stream:
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            if event.get("event") == "cycle_finished" and "index" in event:
                yield event


def cycles_to_keep(records: Iterable[dict[str, Any]], sample_every: int) -> tuple[set[int], set[str]]:
    """The cycles (a board job's: boards) whose ticks and crops an archive keeps, and those crops
    (paths relative to the run directory)."""
    by_cycle: dict[int, list[dict[str, Any]]] = {}
    for record in records:
        by_cycle.setdefault(int(record["index"]), []).append(record)
    kept = {cycle for cycle, group in by_cycle.items()
            if cycle % sample_every == 0 or any(not r.get("success") or r.get("learning_failure") for r in group)}
    crops = {str(path) for cycle in kept for record in by_cycle[cycle]
             for iteration in record.get("servo_iterations") or [] for path in (iteration.get("crops") or {}).values()}
    return kept, crops


def _archive_snapshots(source: Path, target: Path, kept: set[int]) -> tuple[int, int]:
    """Appends the kept ticks of `source` to gzipped `target` (a new member of it); returns (ticks
    kept, ticks dropped)."""
    kept_ticks = dropped_ticks = 0
    components: Any = None
    carry = False
    partial = target.with_name(target.name + ".partial")
    if target.is_file():
        shutil.copyfile(target, partial)
    else:
        partial.unlink(missing_ok=True)
    with open_snapshots(source) as reading, gzip.open(partial, "at", encoding="utf-8") as writing:
        for line in reading:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            if record.get("type") != "tick":
                writing.write(json.dumps(record) + "\n")
                continue
            if "components" in record:
                components = record["components"]
            if int(record.get("cycle", -1)) not in kept:
                dropped_ticks += 1
                carry = carry or "components" in record
                continue
            if carry and "components" not in record and components is not None:
                record["components"] = components
            carry = False
            kept_ticks += 1
            writing.write(json.dumps(record) + "\n")
    os.replace(partial, target)
    return kept_ticks, dropped_ticks


def _note(run_dir: Path) -> dict[str, Any]:
    marker = run_dir / RETENTION_FILE
    return dict(json.loads(marker.read_text(encoding="utf-8"))) if marker.is_file() else {}


def _cycles_in(snapshots: Path) -> set[int]:
    cycles = set()
    with open_snapshots(snapshots) as stream:
        for line in stream:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line
            if record.get("type") == "tick":
                cycles.add(int(record.get("cycle", -1)))
    return cycles


def archive_running(run_dir: Path, snapshots: Path, sample_every: int) -> int:
    """Archive the closed snapshot file `snapshots` of a run that goes on: its kept ticks appended to
    the run's archive, the crops and frames of the cycles it drops removed, the file deleted. Every
    cycle in it has finished (its record is in the event log). Returns the bytes freed."""
    before = directory_bytes(run_dir)
    records = list(_records(run_dir))
    kept, _ = cycles_to_keep(records, sample_every)
    cycles = _cycles_in(snapshots)
    kept_ticks, dropped_ticks = _archive_snapshots(snapshots, run_dir / SNAPSHOT_ARCHIVE, kept)
    snapshots.unlink()
    dropped = cycles - kept
    removed_crops = 0
    for record in records:
        if int(record["index"]) not in dropped:
            continue
        for iteration in record.get("servo_iterations") or []:
            for crop in (iteration.get("crops") or {}).values():
                path = run_dir / str(crop)
                if path.is_file():
                    path.unlink()
                    removed_crops += 1
    for cycle in dropped:
        shutil.rmtree(run_dir / FRAMES_DIR / str(cycle), ignore_errors=True)
    note = _note(run_dir)
    rotated = note.get("while_running", {"cycles_archived": 0, "cycles_kept": [], "ticks": {"kept": 0, "dropped": 0}, "crops_removed": 0})
    rotated["cycles_archived"] += len(cycles)
    rotated["cycles_kept"] = sorted(set(rotated["cycles_kept"]) | (cycles & kept))
    rotated["ticks"] = {"kept": rotated["ticks"]["kept"] + kept_ticks, "dropped": rotated["ticks"]["dropped"] + dropped_ticks}
    rotated["crops_removed"] += removed_crops
    write_json_atomic(run_dir / RETENTION_FILE, {**note, "sample_every_cycles": sample_every, "while_running": rotated})
    return max(before - directory_bytes(run_dir), 0)


def archive_run(run_dir: Path, sample_every: int) -> int:
    """Archive one finished run in place; returns the bytes it freed (0: already archived)."""
    note = _note(run_dir)
    if note.get("archived"):
        return 0
    before = directory_bytes(run_dir)
    kept, crops = cycles_to_keep(_records(run_dir), sample_every)
    ticks = {"kept": 0, "dropped": 0}
    source = run_dir / SNAPSHOT_FILE
    if source.is_file():
        ticks["kept"], ticks["dropped"] = _archive_snapshots(source, run_dir / SNAPSHOT_ARCHIVE, kept)
        source.unlink()
    crop_dir = run_dir / CROPS_DIR
    removed_crops = 0
    if crop_dir.is_dir():
        for path in crop_dir.iterdir():
            if path.suffix != ".json" and f"{CROPS_DIR}/{path.name}" not in crops:
                path.unlink()
                removed_crops += 1
    frames = run_dir / FRAMES_DIR
    if frames.is_dir():
        for cycle_dir in frames.iterdir():
            if cycle_dir.name.isdigit() and int(cycle_dir.name) not in kept:
                shutil.rmtree(cycle_dir)
    write_json_atomic(run_dir / RETENTION_FILE, {**note, "archived": True, "sample_every_cycles": sample_every,
                                                 "cycles_kept": sorted(kept), "ticks": ticks, "crops_removed": removed_crops})
    return max(before - directory_bytes(run_dir), 0)


def drop_records(run_dir: Path) -> None:
    """Everything but the summary, the event log and the retention note."""
    for name in (SNAPSHOT_FILE, SNAPSHOT_ARCHIVE):
        (run_dir / name).unlink(missing_ok=True)
    for directory in (CROPS_DIR, FRAMES_DIR):
        shutil.rmtree(run_dir / directory, ignore_errors=True)
    marker = run_dir / RETENTION_FILE
    note = json.loads(marker.read_text(encoding="utf-8")) if marker.is_file() else {}
    write_json_atomic(marker, {**note, "records_dropped": True})


def enforce(runs_dir: Path, policy: RetentionPolicy, running: Path | None = None) -> RetentionReport:
    """Archive every run of `runs_dir` (one component's or job's) but the newest
    `policy.keep_full_runs` and `running`; then, over the budget, drop the oldest runs' records."""
    runs = sorted((p for p in runs_dir.iterdir() if p.is_dir()), key=lambda p: p.name) if runs_dir.is_dir() else []
    finished = [run for run in runs if running is None or run.resolve() != running.resolve()]
    older = finished[: max(len(finished) - policy.keep_full_runs, 0)]
    archived = [run for run in older if archive_run(run, policy.sample_every_cycles) > 0]
    used = sum(directory_bytes(run) for run in runs)
    dropped: list[Path] = []
    budget = None if policy.budget_mb is None else policy.budget_mb * MB
    if budget is not None:
        for run in older:
            if used <= budget:
                break
            note = run / RETENTION_FILE
            if note.is_file() and json.loads(note.read_text(encoding="utf-8")).get("records_dropped"):
                continue
            before = directory_bytes(run)
            drop_records(run)
            used -= before - directory_bytes(run)
            dropped.append(run)
    over = None
    if budget is not None and used > budget:
        over = (f"{runs_dir}: the runs use {used / MB:.0f} MB, over records.budget_mb ({policy.budget_mb:.0f} MB), with only "
                f"the newest {policy.keep_full_runs} kept whole: raise records.budget_mb or lower records.keep_full_runs "
                "in the cell config")
        logger.warning("%s", over)
    for run in dropped:
        logger.info("records: dropped the snapshots, crops and frames of %s (over records.budget_mb)", run)
    return RetentionReport(archived, dropped, used / MB, over)


def check_free_disk(path: Path, min_free_mb: float, consequence: str) -> None:
    """Raise DiskSpaceError when the disk that holds `path` (or its nearest existing parent) has less
    than `min_free_mb` free; `consequence` says what the cell does about it."""
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    free = shutil.disk_usage(existing).free
    if free < min_free_mb * MB:
        raise DiskSpaceError(f"{existing}: {free / MB:.0f} MB free on its disk, below records.min_free_mb ({min_free_mb:.0f} MB) "
                             f"in the cell config: {consequence}; free some space (older runs' records can go: the "
                             "datasets and models cannot) or move the workspace to a larger disk")


def policy_of(records: Any) -> RetentionPolicy:
    """The policy a cell config's `records:` section asks for."""
    return RetentionPolicy(records.keep_full_runs, records.sample_every_cycles, records.budget_mb, records.rotate_every_cycles)
