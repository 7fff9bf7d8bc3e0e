"""`cell` end to end on the sim: run, summary, snapshots, determinism, tree, check."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from behaviors.snapshots import load_snapshots
from cell.cli.main import app
from tests.conftest import COMPONENTS, SIM_CELL

RECORD_FIELDS = {
    "index", "success", "time_s", "attempts", "servo_used", "center_hit",
    "retrospective_error_mm", "true_initial_error_mm",
}


def run_cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(app, args)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def only_run_dir(workspace: Path, component: str) -> Path:
    runs = sorted((workspace / component / "runs").iterdir())
    assert len(runs) == 1
    return runs[0]


@pytest.mark.slow
def test_run_writes_summary_snapshots_and_frames(tmp_path: Path) -> None:
    code, output = run_cli([
        "run", str(COMPONENTS / "ph.yaml"), "--cell", str(SIM_CELL), "--insertions", "2",
        "--initial-error-mm", "0.5", "--seed", "4", "--workspace", str(tmp_path), "--frames", "--no-learning",
    ])
    assert code == 0, output
    run_dir = only_run_dir(tmp_path, "ph")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["complete"] and len(summary["records"]) == 2
    for record in summary["records"]:
        assert RECORD_FIELDS <= set(record)
        assert record["success"] is True and record["servo_used"] is False
        assert record["time_s"] > 0 and record["attempts"] >= 1
        assert record["center_hit"] == (record["attempts"] == 1)
        # the search stops at the first point of the success disc: never further than the true error
        # plus the clearance
        assert record["retrospective_error_mm"] <= record["true_initial_error_mm"] + summary["insertion_tolerance_mm"] / 2 + 0.1
        assert len(record["frames"]) == 2 and all(Path(p).stat().st_size > 1000 for p in record["frames"])
    snapshots = list(load_snapshots(run_dir))
    assert snapshots[-1]["root_status"] == "SUCCESS" and snapshots[-1]["cycle"] == 1
    assert [s["tick"] for s in snapshots] == sorted(s["tick"] for s in snapshots)
    assert any(c["key"] == "/cycle/search_start" for s in snapshots for c in s["blackboard"])
    assert all(s["sim_time_s"] >= 0 and s["wall_time_s"] >= 0 for s in snapshots)
    code, shown = run_cli(["snapshots", str(run_dir), "--tick", str(snapshots[5]["tick"])])
    assert code == 0 and f"tick {snapshots[5]['tick']}" in shown and "{-} Cycle[ph]" in shown
    events = [json.loads(line)["event"] for line in (run_dir / "events.jsonl").read_text().splitlines()]
    assert events == ["run_started", "cycle_finished", "cycle_finished", "run_finished"]


def test_failed_cycle_prints_its_snapshot_and_snapshots_finds_it(tmp_path: Path, write_recipe: Callable[..., Path]) -> None:
    narrow = write_recipe("led", {"spiral": {"search_radius_mm": 0.1}})
    code, output = run_cli([
        "run", str(narrow), "--cell", str(SIM_CELL), "--insertions", "1", "--initial-error-mm", "1.0",
        "--seed", "2", "--workspace", str(tmp_path),
    ])
    assert code == 0
    assert "ReportRejected [✕] -- part rejected: spiral search exhausted" in output
    run_dir = only_run_dir(tmp_path, "led")
    record = json.loads((run_dir / "summary.json").read_text())["records"][0]
    assert record["success"] is False and record["outcome"] == "rejected" and record["time_s"] is None
    code, shown = run_cli(["snapshots", str(run_dir), "--failures"])
    assert code == 0 and "root FAILURE" in shown and "spiral search exhausted" in shown


def summary_records(workspace: Path, seed: int, component: str = "c2", cell: Path = SIM_CELL) -> list[dict]:
    code, output = run_cli([
        "run", str(COMPONENTS / f"{component}.yaml"), "--cell", str(cell), "--insertions", "3",
        "--initial-error-mm", "1.0", "--seed", str(seed), "--workspace", str(workspace), "--no-snapshots",
        "--no-learning",
    ])
    assert code == 0, output
    return json.loads((only_run_dir(workspace, component) / "summary.json").read_text())["records"]


TIMES = {"time_s", "cycle_time_s", "time_split_s", "phases", "phase_s"}


@pytest.mark.slow
def test_same_seed_same_run_other_seed_other_run(tmp_path: Path, write_cell: Callable[..., Path]) -> None:
    # the controller's own time is charged at its measured wall time: only the clock may differ
    first = summary_records(tmp_path / "a", seed=11)
    second = summary_records(tmp_path / "b", seed=11)
    other = summary_records(tmp_path / "c", seed=12)
    assert [{k: v for k, v in r.items() if k not in TIMES} for r in first] == [
        {k: v for k, v in r.items() if k not in TIMES} for r in second
    ]
    assert [r["true_initial_error_mm"] for r in first] != [r["true_initial_error_mm"] for r in other]
    # without it, the same seed gives the same run to the last digit
    simulated_only = write_cell({"backend": {"time_model": {"charge_compute_time": False}}})
    exact = summary_records(tmp_path / "d", seed=11, cell=simulated_only)
    assert exact == summary_records(tmp_path / "e", seed=11, cell=simulated_only)
    # and the charged runs differ from it by the controller's own time only: some, and a small part of a cycle
    for charged in (first, second):
        for with_compute, without in zip(charged, exact, strict=True):
            assert 0 < with_compute["time_s"] - without["time_s"] < 0.1 * without["time_s"]


def test_tree_and_check_commands() -> None:
    code, shown = run_cli(["tree", str(COMPONENTS / "dsub.yaml"), "--cell", str(SIM_CELL)])
    assert code == 0
    for name in ("GraspWithRetry", "MoveAboveHole", "ServoEnabled", "SpiralSearch", "RejectPart", "ReleaseAndRetract"):
        assert name in shown
    code, shown = run_cli(["check", *(str(p) for p in sorted(COMPONENTS.glob("*.yaml"))), "--cell", str(SIM_CELL)])
    assert code == 0 and shown.count(": ok") == 6


@pytest.mark.parametrize("args", [["snapshots", "/nonexistent/run"], ["run", "/nonexistent/x.yaml"]])
def test_missing_paths_are_one_line_errors(args: list[str]) -> None:
    code, output = run_cli(args)
    assert code == 2 and output.startswith("error:") and "Traceback" not in output


@pytest.mark.slow
def test_interrupting_a_run_keeps_every_finished_cycle(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    process = subprocess.Popen(
        [sys.executable, "-m", "cell.cli.main", "run", str(COMPONENTS / "led.yaml"), "--cell", str(SIM_CELL),
         "--insertions", "500", "--initial-error-mm", "1.0", "--workspace", str(tmp_path), "--no-snapshots",
         "--no-learning"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 60
    summary_path = None
    while time.monotonic() < deadline:
        found = list(tmp_path.glob("led/runs/*/summary.json"))
        if found and len(json.loads(found[0].read_text())["records"]) >= 2:
            summary_path = found[0]
            break
        time.sleep(0.05)
    assert summary_path is not None, "the run never finished two cycles"
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130
    assert "Traceback" not in output and "interrupted:" in output
    summary = json.loads(summary_path.read_text())
    assert summary["interrupted"] is True and summary["complete"] is False
    assert len(summary["records"]) >= 2 and all(r["success"] for r in summary["records"])


def test_world_changes_are_checked_by_the_backend_that_would_script_them(tmp_path: Path) -> None:
    led = str(COMPONENTS / "led.yaml")
    code, output = run_cli(["run", led, "--cell", str(SIM_CELL), "--shift", "camera_moved@x", "--workspace", str(tmp_path)])
    assert code == 2 and "--shift 'camera_moved@x': expected KIND@N" in output and "Traceback" not in output
    ur_cell = str(SIM_CELL.parent / "ur.yaml")
    code, output = run_cli(["run", led, "--cell", ur_cell, "--shift", "lighting@2", "--workspace", str(tmp_path)])
    assert code == 2 and "backend.type: world changes (lighting@2) need a simulated cell" in output
    assert not (tmp_path / "led" / "runs").exists() or not any((tmp_path / "led" / "runs").iterdir()), "refused before a run began"


def test_a_table_printed_into_a_pipe_keeps_every_cell_whole(monkeypatch: pytest.MonkeyPatch) -> None:
    from rich.table import Table

    from cell.cli import shared as cli_shared

    monkeypatch.setenv("COLUMNS", "80")
    table = Table(*(f"column {n}" for n in range(9)))
    table.add_row(*(f"value-{n}-of-a-long-cell @servo{n}" for n in range(9)))
    with cli_shared.out.capture() as captured:
        cli_shared.print_table(table)
    text = captured.get()
    assert not cli_shared.out.is_terminal
    assert all(f"value-{n}-of-a-long-cell @servo{n}" in text for n in range(9)), text
    assert "…" not in text


def test_a_cell_config_with_the_old_training_key_is_told_to_rename_it(write_cell: Callable[..., Path]) -> None:
    cell = write_cell({"training": {"executor": "local"}}, name="old-key.yaml")
    result = CliRunner().invoke(app, ["check", str(COMPONENTS / "led.yaml"), "--cell", str(cell)])
    assert result.exit_code == 2, result.output
    assert "old-key.yaml" in result.output and "now `trainer:`" in result.output and "rename the key" in result.output
    assert "Traceback" not in result.output
