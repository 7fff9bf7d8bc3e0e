"""End to end on a small but real configuration: a servoing model, a camera that moves, the monitor
declares drift (and, without the move, does not), servoing off, new data, a model validated on the
new insertions only, servoing back on; no insertion lost."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from core.recipe import load_recipe
from tests.conftest import SIM_CELL, cell_command, deep_update

# The monitor's own rule (first-point rate against what the model's validation error predicts) with
# a short window, and a mean offset limit of the LED's clearance radius: a model that fits the cell
# stays well inside it, one that no longer does not. Corrections are bounded so that the spiral
# (1.5 mm) still covers the hole whatever a misled model predicts.
DRIFT = {
    "monitor": {"window": 4, "min_observations": 3, "min_first_point_ratio": 0.6, "max_mean_offset_mm": 0.1,
                "recollect_insertions": 1},
    "servo": {"max_correction_mm": 0.6},
}


def drift_setup(trained_led: tuple[Path, Path], tmp_path: Path) -> tuple[Path, Path]:
    recipe, trained = trained_led
    data = deep_update(yaml.safe_load(recipe.read_text()), DRIFT)
    watched = tmp_path / "led.yaml"
    watched.write_text(yaml.safe_dump(data, sort_keys=False))
    assert load_recipe(watched).appearance_hash() == load_recipe(recipe).appearance_hash(), "the trained model still fits"
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    return watched, workspace


def run(recipe: Path, workspace: Path, insertions: int, *extra: str) -> tuple[dict[str, Any], list[dict[str, Any]], Path]:
    summary = cell_command("run", str(recipe), "--cell", str(SIM_CELL), "--insertions", str(insertions),
                           "--initial-error-mm", "0.3", "--seed", "11", "--workspace", str(workspace), *extra)
    run_dir = sorted((workspace / "led" / "runs").iterdir())[-1]
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    return summary, events, run_dir


@pytest.mark.slow
def test_without_a_change_of_the_cell_the_monitor_raises_nothing(trained_led: tuple[Path, Path], tmp_path: Path) -> None:
    recipe, workspace = drift_setup(trained_led, tmp_path)
    summary, events, _ = run(recipe, workspace, 8, "--no-snapshots")
    assert all(r["success"] and r["servo_used"] for r in summary["records"])
    assert "drift_detected" not in [e["event"] for e in events]
    verdicts = [r["monitor"] for r in summary["records"]]
    assert verdicts[-1]["observations"] == 4 and not any(v["drift"] for v in verdicts)


@pytest.mark.slow
def test_a_moved_camera_is_detected_relearnt_on_new_data_and_servoing_comes_back(
    trained_led: tuple[Path, Path], tmp_path: Path
) -> None:
    recipe, workspace = drift_setup(trained_led, tmp_path)
    summary, events, run_dir = run(recipe, workspace, 20, "--shift", "camera_moved@3")
    records = summary["records"]
    assert all(r["success"] for r in records), "drift never costs an insertion: spiral search catches every one"

    names = [e["event"] for e in events]
    drift = names.index("drift_detected")
    back_on = names.index("servo_enabled", drift)
    assert "insertion_collected" in names[drift:back_on] and "training_started" in names[drift:back_on]
    detected = events[drift]
    assert detected["reason"].startswith("drift")
    assert (detected["mean_offset_mm"] > detected["max_mean_offset_mm"]
            or detected["first_point_rate"] <= detected["min_first_point_rate"]), f"detected by neither of its criteria: {detected}"
    assert detected["insertions"] == 6 and detected["required"] == 7

    servoed = [r["servo_used"] for r in records]
    drift_cycle = next(i for i, r in enumerate(records) if r["monitor"] and r["monitor"]["drift"])
    assert drift_cycle >= 3, "nothing is wrong before the camera moves (from the 4th grasp on)"
    assert all(servoed[: drift_cycle + 1]) and not servoed[drift_cycle + 1], "servoing is off from the cycle after the drift"
    assert True in servoed[drift_cycle + 1 :], "and back on once the new model passes the gate"

    metrics = json.loads((Path(events[back_on]["model_dir"]) / "metrics.json").read_text())
    assert metrics["validation_insertions"] and all(i >= 6 for i in metrics["validation_insertions"]), (
        "the new model is judged on insertions collected after the drift"
    )
    history = [h["event"] for h in json.loads((workspace / "led" / "servo.json").read_text())["history"]]
    first_drift = history.index("drift_detected")
    switched_on_events = ("servo_enabled", "servo_provisional")  # the early model first, then the final one
    assert history[0] in switched_on_events and "servo_enabled" in history[:first_drift], "on (final before the run)"
    assert any(event in switched_on_events for event in history[first_drift:]), "off on drift, on again"

    lines = [json.loads(line) for line in (run_dir / "snapshots.jsonl").read_text().splitlines()]
    assert any("servoing off, collecting 1 more" in text for line in lines for text in line.get("feedback", {}).values())
    servoing = [line["components"]["led"]["servoing"] for line in lines if "components" in line]
    switches = [value for i, value in enumerate(servoing) if i == 0 or value != servoing[i - 1]]
    # a model retrained on the first insertions after the move may still not fit (the monitor then
    # says so again, and the run may end while it re-learns): each drift and each recovery is one change
    assert switches[:3] == [True, False, True] and all(a != b for a, b in zip(switches, switches[1:], strict=False))
    # servoing comes back on with a final model (servo_enabled) or a provisional one (servo_provisional);
    # a provisional model may also be followed by a better one while servoing stays on
    switched_on = names.count("servo_enabled") + names.count("servo_provisional")
    assert switches.count(False) == names.count("drift_detected") and switches.count(True) <= 1 + switched_on

    status = CliRunner().invoke(app, ["status", str(workspace)])
    assert status.exit_code == 0, status.output
    row = next(line for line in status.output.splitlines() if line.strip("│ ").startswith("led "))
    cells = [cell.strip() for cell in row.strip().strip("│").split("│")]
    # the table shows where the run ended: on, or off and re-learning
    assert cells[0] == "led" and (cells[1] == "on" if switches[-1] else cells[1].startswith("off")), row
