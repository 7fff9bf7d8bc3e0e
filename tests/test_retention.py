"""What the cell keeps of its runs: older runs archived to their failed and sampled cycles, the oldest
runs' records dropped over the budget, summaries and event logs never touched, and a run that does
not start (or stops after its cycle) when the disk is nearly full."""

from __future__ import annotations

import gzip
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from behaviors.snapshots import load_snapshots
from cell.cli.main import app
from cell.viewer.run_log import RunLog
from core.errors import DiskSpaceError
from core.retention import (
    RETENTION_FILE,
    SNAPSHOT_ARCHIVE,
    RetentionPolicy,
    archive_run,
    archive_running,
    check_free_disk,
    directory_bytes,
    enforce,
)
from core.workspace import SNAPSHOT_FILE
from tests.conftest import ROOT

LED = ROOT / "configs" / "components" / "led.yaml"

TREE = [{"name": "Cycle", "type": "Sequence", "kind": "sequence", "depth": 0, "memory": True}]


def write_run(run_dir: Path, cycles: int, failed: set[int], ticks_per_cycle: int = 5, crop_bytes: int = 2000) -> None:
    """A finished run as the cell writes it: its tree snapshots, event log, summary and crops (one
    servo iteration per cycle); the learning state changes in the middle of every cycle."""
    (run_dir / "crops").mkdir(parents=True)
    snapshots, events, records = [json.dumps({"type": "tree", "nodes": TREE})], [], []
    tick = 0
    for cycle in range(cycles):
        for step in range(ticks_per_cycle):
            line = {"type": "tick", "tick": tick, "cycle": cycle, "sim_time_s": tick * 0.1, "wall_time_s": tick * 0.01,
                    "root_status": "RUNNING" if step < ticks_per_cycle - 1 else ("FAILURE" if cycle in failed else "SUCCESS"),
                    "status": "R", "feedback": {}, "blackboard": []}
            if step == 2:
                line["components"] = {"led": {"insertions": cycle}}
            snapshots.append(json.dumps(line))
            tick += 1
        crops = {camera: f"crops/led-{cycle:06d}_{camera}.jpg" for camera in ("cam_left", "cam_right")}
        for path in crops.values():
            (run_dir / path).write_bytes(b"\xff" * crop_bytes)
        record = {"index": cycle, "success": cycle not in failed, "learning_failure": None, "servo_iterations": [{"crops": crops}]}
        records.append(record)
        events.append(json.dumps({"event": "cycle_finished", **record}))
    (run_dir / SNAPSHOT_FILE).write_text("\n".join(snapshots) + "\n")
    (run_dir / "events.jsonl").write_text("\n".join(events) + "\n")
    (run_dir / "summary.json").write_text(json.dumps({"records": records}))


def test_an_archived_run_keeps_its_failed_and_sampled_cycles_and_every_record(tmp_path: Path) -> None:
    run = tmp_path / "runs" / "20261201-080000-seed0"
    write_run(run, cycles=30, failed={7, 21})
    summary, events = (run / "summary.json").read_bytes(), (run / "events.jsonl").read_bytes()
    before = directory_bytes(run)
    freed = archive_run(run, sample_every=10)
    assert 0 < freed < before and not (run / SNAPSHOT_FILE).exists() and (run / SNAPSHOT_ARCHIVE).is_file()
    assert (run / "summary.json").read_bytes() == summary and (run / "events.jsonl").read_bytes() == events
    kept = {0, 7, 10, 20, 21}
    ticks = list(load_snapshots(run))
    assert {t["cycle"] for t in ticks} == kept and len(ticks) == 5 * len(kept)
    assert sorted(p.name for p in (run / "crops").iterdir()) == sorted(f"led-{c:06d}_{cam}.jpg" for c in kept for cam in ("cam_left", "cam_right"))
    note = json.loads((run / RETENTION_FILE).read_text())
    assert note["cycles_kept"] == sorted(kept) and note["ticks"] == {"kept": 25, "dropped": 125}
    assert archive_run(run, sample_every=10) == 0, "an archive is archived once"
    log = RunLog(run)
    log.refresh()
    assert len(log.ticks) == 25 and log.structure == TREE and log.torn_tail() is None


def test_the_learning_state_a_dropped_span_changed_reaches_the_next_kept_tick(tmp_path: Path) -> None:
    run = tmp_path / "run"
    write_run(run, cycles=12, failed=set(), ticks_per_cycle=2)  # the state changes at step 2: never, with 2 ticks
    lines = (run / SNAPSHOT_FILE).read_text().splitlines()
    changed = json.loads(lines[4])  # cycle 1's first tick: a change inside a cycle that will be dropped
    changed["components"] = {"led": {"insertions": 99}}
    lines[4] = json.dumps(changed)
    (run / SNAPSHOT_FILE).write_text("\n".join(lines) + "\n")
    archive_run(run, sample_every=10)
    with gzip.open(run / SNAPSHOT_ARCHIVE, "rt") as stream:
        ticks = [json.loads(line) for line in stream if '"tick"' in line]
    first_of_cycle_10 = next(t for t in ticks if t["cycle"] == 10)
    assert first_of_cycle_10["components"] == {"led": {"insertions": 99}}
    assert "components" not in next(t for t in ticks if t["cycle"] == 0)


def test_the_newest_runs_stay_whole_and_over_the_budget_the_oldest_lose_their_records_first(tmp_path: Path) -> None:
    runs = tmp_path / "led" / "runs"
    names = [f"2026120{day}-080000-seed0" for day in range(1, 6)]
    for name in names:
        write_run(runs / name, cycles=20, failed={3}, crop_bytes=20000)
    whole = directory_bytes(runs / names[-1])
    report = enforce(runs, RetentionPolicy(keep_full_runs=2, sample_every_cycles=10, budget_mb=None))
    assert [run.name for run in report.archived] == names[:3] and report.dropped == [] and report.over_budget is None
    assert all((runs / name / SNAPSHOT_FILE).is_file() for name in names[3:])
    archived = directory_bytes(runs / names[0])
    budget_mb = (2 * whole + 1.5 * archived) / 2**20  # room for the two whole runs and one and a half archives
    report = enforce(runs, RetentionPolicy(keep_full_runs=2, sample_every_cycles=10, budget_mb=budget_mb))
    assert [run.name for run in report.dropped] == names[:2] and report.used_mb <= budget_mb
    for name in names[:2]:
        assert sorted(p.name for p in (runs / name).iterdir()) == sorted([RETENTION_FILE, "events.jsonl", "summary.json"])
        assert json.loads((runs / name / RETENTION_FILE).read_text())["records_dropped"] is True
    assert (runs / names[2] / SNAPSHOT_ARCHIVE).is_file()
    tight = enforce(runs, RetentionPolicy(keep_full_runs=2, sample_every_cycles=10, budget_mb=whole / 2**20))
    assert tight.over_budget is not None and "records.budget_mb" in tight.over_budget and "keep_full_runs" in tight.over_budget
    assert (runs / names[-1] / SNAPSHOT_FILE).is_file() and (runs / names[-2] / SNAPSHOT_FILE).is_file(), "the newest stay whole"


def test_the_run_in_progress_is_never_archived(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for name in ("a", "b"):
        write_run(runs / name, cycles=3, failed=set())
    report = enforce(runs, RetentionPolicy(keep_full_runs=1, sample_every_cycles=10, budget_mb=None), running=runs / "b")
    assert report.archived == [] and (runs / "b" / SNAPSHOT_FILE).is_file()


def test_too_little_free_disk_is_one_clear_line_and_no_run(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    with pytest.raises(DiskSpaceError, match=r"below records.min_free_mb .*: nothing; free some space"):
        check_free_disk(tmp_path / "not" / "yet", 1e12, "nothing")
    cell = write_cell({"records": {"min_free_mb": 1e12}})
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell), "--workspace", str(tmp_path / "ws"), "--insertions", "1"])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "below records.min_free_mb (1000000000000 MB) in the cell config: the run was not started" in result.output
    assert not list((tmp_path / "ws").glob("*/runs/*")), "no run was started"


def test_cell_status_shows_each_components_disk_use(tmp_path: Path) -> None:
    component = tmp_path / "ws" / "led"
    write_run(component / "runs" / "20261201-080000-seed0", cycles=10, failed=set(), crop_bytes=100_000)
    (component / "dataset" / "insertions" / "000000").mkdir(parents=True)
    (component / "dataset" / "insertions" / "000000" / "s0000_cam_left.png").write_bytes(b"\0" * 3 * 2**20)
    (component / "servo.json").write_text(json.dumps({"enabled": False, "required_insertions": 10}))
    result = CliRunner().invoke(app, ["status", str(tmp_path / "ws")], env={"COLUMNS": "400"})
    assert result.exit_code == 0, result.output
    assert "runs 2 MB, data 3 MB, models 0.0 MB" in result.output


def test_a_run_stops_after_the_cycle_that_leaves_the_disk_too_full_with_everything_finished_recorded(
    write_cell: Callable[..., Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk fills while the run goes on (another writer on it): the run ends after the cycle in
    progress, one line, its summary holding that cycle and why it stopped."""
    import shutil

    import core.retention

    real = shutil.disk_usage
    calls = []

    def filling(path: Path) -> Any:
        calls.append(path)
        usage = real(path)
        return usage._replace(free=usage.free if len(calls) == 1 else 10 * 2**20)  # the start's check passes, then 10 MB

    monkeypatch.setattr(core.retention.shutil, "disk_usage", filling)
    cell = write_cell({"records": {"min_free_mb": 100}})
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell), "--workspace", str(tmp_path / "ws"), "--insertions", "3",
                                      "--no-learning", "--no-snapshots"])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "10 MB free on its disk, below records.min_free_mb (100 MB) in the cell config: the run stopped" in result.output
    [summary_path] = (tmp_path / "ws").glob("led/runs/*/summary.json")
    summary = json.loads(summary_path.read_text())
    assert len(summary["records"]) == 1 and "below records.min_free_mb" in summary["stopped"]


def test_a_running_run_archives_the_cycles_it_closed_and_keeps_the_rest_whole(tmp_path: Path) -> None:
    run = tmp_path / "run"
    write_run(run, cycles=12, failed={5})
    lines = (run / SNAPSHOT_FILE).read_text().splitlines()
    closed = run / "snapshots.jsonl.closed"
    closed.write_text("\n".join(lines[: 1 + 5 * 8]) + "\n")  # the tree and cycles 0-7, closed after cycle 7
    (run / SNAPSHOT_FILE).write_text("\n".join([lines[0], *lines[1 + 5 * 8:]]) + "\n")  # cycles 8-11, still being written
    archive_running(run, closed, sample_every=4)
    assert not closed.exists()
    ticks = list(load_snapshots(run))
    assert [t["cycle"] for t in ticks[::5]] == [0, 4, 5, 8, 9, 10, 11], "archived: failed and sampled; the rest whole"
    crops = {p.name for p in (run / "crops").iterdir()}
    assert crops == {f"led-{c:06d}_{cam}.jpg" for c in (0, 4, 5, 8, 9, 10, 11) for cam in ("cam_left", "cam_right")}
    note = json.loads((run / RETENTION_FILE).read_text())
    assert note["while_running"]["cycles_archived"] == 8 and note["while_running"]["cycles_kept"] == [0, 4, 5]
    assert archive_run(run, sample_every=4) > 0, "a running run's note is not an archived run's"
    assert [t["cycle"] for t in load_snapshots(run)][::5] == [0, 4, 5, 8], "its end archives the rest the same way"


def test_the_viewer_follows_a_long_run_into_its_new_snapshot_file(tmp_path: Path) -> None:
    run = tmp_path / "run"
    write_run(run, cycles=4, failed=set())
    log = RunLog(run)
    log.refresh()
    assert len(log.ticks) == 20
    tree = json.dumps({"type": "tree", "nodes": TREE})
    (run / SNAPSHOT_FILE).replace(run / "old")
    tick = {"type": "tick", "tick": 20, "cycle": 4, "sim_time_s": 2.0, "wall_time_s": 0.2, "root_status": "RUNNING",
            "status": "R", "feedback": {}, "blackboard": []}
    (run / SNAPSHOT_FILE).write_text(tree + "\n" + json.dumps(tick) + "\n")
    log.refresh()
    assert [t["tick"] for t in log.ticks[-2:]] == [19, 20] and not log.warnings


def test_a_long_run_of_the_cell_archives_its_snapshots_as_it_goes(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell = write_cell({"records": {"rotate_every_cycles": 2, "sample_every_cycles": 2}})
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell), "--workspace", str(tmp_path / "ws"), "--insertions", "5",
                                      "--no-learning"])
    assert result.exit_code == 0, result.output
    [run] = (tmp_path / "ws").glob("led/runs/*")
    records = json.loads((run / "summary.json").read_text())["records"]
    failed = {r["index"] for r in records if not r["success"]}
    expected = {0, 2} | ({0, 1, 2, 3} & failed) | {4}
    ticks = list(load_snapshots(run))
    assert {t["cycle"] for t in ticks} == expected and (run / SNAPSHOT_ARCHIVE).is_file() and (run / SNAPSHOT_FILE).is_file()
    assert [t["tick"] for t in ticks] == sorted(t["tick"] for t in ticks)
    events = [json.loads(line)["event"] for line in (run / "events.jsonl").read_text().splitlines()]
    assert events.count("records_rotated") == 2
    assert all("components" not in t or t["components"] for t in ticks)
    shown = CliRunner().invoke(app, ["snapshots", str(run), "--cycle", "4"])
    assert shown.exit_code == 0 and "cycle 4" in shown.output, shown.output


@pytest.mark.slow  # 8 s: three runs of the cell
def test_a_run_over_its_budget_drops_the_older_runs_records_then_stops_its_own_and_goes_on(
    write_cell: Callable[..., Path], tmp_path: Path
) -> None:
    """The budget is spent while the run goes on: the run's records are archived, the oldest run
    beyond the ones kept whole loses its records, and then, still over, the run writes no further
    snapshots or crops, says so once, and inserts every part it was asked for."""
    workspace = tmp_path / "ws"
    for _ in range(2):
        first = CliRunner().invoke(app, ["run", str(LED), "--cell", str(write_cell({"records": {"keep_full_runs": 1}})), "--workspace", str(workspace),
                                         "--insertions", "1", "--no-learning"])
        assert first.exit_code == 0, first.output
    older = sorted((workspace / "led" / "runs").iterdir())
    assert all((run / SNAPSHOT_FILE).stat().st_size > 0 for run in older)
    enforce(workspace / "led" / "runs", RetentionPolicy(1, 10, None), running=None)  # as the next run's start archives them
    budget_mb = (directory_bytes(workspace / "led" / "runs") + 2_000) / 2**20  # the older runs fit, with 2 kB to spare
    cell = write_cell({"records": {"keep_full_runs": 1, "budget_mb": budget_mb, "rotate_every_cycles": None}})
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell), "--workspace", str(workspace), "--insertions", "10",
                                      "--no-learning"])
    assert result.exit_code == 0, result.output
    [run] = [p for p in (workspace / "led" / "runs").iterdir() if p not in older]
    summary = json.loads((run / "summary.json").read_text())
    assert len(summary["records"]) == 10 and "writes no further snapshots or crops" in summary["records_stopped"]
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    over = [e for e in events if e["event"] == "records_over_budget"]
    assert over[0]["dropped"] == [older[0].name], "the oldest beyond the one kept whole, once this run spent the spare"
    assert over[-1]["used_mb"] > budget_mb, "stopped only while still over"
    assert json.loads((older[0] / RETENTION_FILE).read_text())["records_dropped"] and not (older[0] / SNAPSHOT_FILE).exists()
    assert (older[1] / SNAPSHOT_FILE).stat().st_size > 0, "the newest older run stays whole"
    stopped_after = next(e for e in events if e["event"] == "records_stopped")
    last_recorded = max(e["index"] for e in events if e["event"] == "cycle_finished" and e["wall_time"] <= stopped_after["wall_time"])
    assert last_recorded < 9 and max(t["cycle"] for t in load_snapshots(run)) == last_recorded, "no ticks after the stop"
    assert sum(e["event"] == "records_stopped" for e in events) == 1
