"""End to end: a new component configures itself (collect, train in the background, servo on)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cell.cli.main import app
from tests.conftest import SIM_CELL

TINY = {
    "servo": {"crop_size_px": 48, "crop_span_mm": 5.0},
    "collection": {"insertions": 3, "samples_per_insertion": 8, "more_insertions": 1, "refine_steps": 4},
    # A threshold any model passes and a monitor that never declares drift: these tests are about the
    # gate's plumbing (training in the background, the switch, a restart, bad files); whether what the
    # cell learns is any good is test_a_model_trained_on_collected_data_reduces_the_true_error_of_the_approach.
    "training": {"max_epochs": 1, "batch_size": 8, "validation_insertions": 1, "rmse_threshold_mm": 50.0, "final_confidence": None},
    "monitor": {"min_first_point_ratio": 0.0, "max_mean_offset_mm": 100.0},
}


def run(recipe: Path, workspace: Path, insertions: int, seed: int = 0, initial_error_mm: float = 0.3) -> dict:
    result = CliRunner().invoke(app, [
        "run", str(recipe), "--cell", str(SIM_CELL), "--insertions", str(insertions), "--initial-error-mm", str(initial_error_mm),
        "--seed", str(seed), "--workspace", str(workspace), "--no-snapshots",
    ])
    assert result.exit_code == 0, result.output
    runs = sorted((workspace / "led" / "runs").iterdir())
    return json.loads((runs[-1] / "summary.json").read_text())


def events_of(workspace: Path) -> list[str]:
    runs = sorted((workspace / "led" / "runs").iterdir())
    return [json.loads(line)["event"] for line in (runs[-1] / "events.jsonl").read_text().splitlines()]


@pytest.fixture
def tiny_recipe(write_recipe: Callable[..., Path]) -> Path:
    return write_recipe("led", TINY)


@pytest.mark.slow
def test_the_gate_switches_servoing_on_after_its_own_background_training_and_a_restart_keeps_it(tiny_recipe: Path, tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    summary = run(tiny_recipe, workspace, insertions=12)
    records = summary["records"]
    collected = [r["collected_insertion"] for r in records if r["collected_insertion"] is not None]
    assert collected == [0, 1, 2]
    assert not any(r["servo_used"] for r in records[:3]), "a new component starts with spiral search only"
    events = events_of(workspace)
    assert events.index("training_started") < events.index("servo_enabled")
    first_servo = next(i for i, r in enumerate(records) if r["servo_used"])
    assert first_servo >= 3 and all(r["servo_used"] for r in records[first_servo:])
    for record in records[first_servo:]:
        assert len(record["servo_iterations"]) >= 1 and record["residual_after_servo_mm"] is not None
    state = json.loads((workspace / "led" / "servo.json").read_text())
    assert state["enabled"] and (workspace / "led" / state["model"]).is_file()
    truth = json.loads((workspace / "led" / "dataset" / "insertions" / "000000" / "truth.json").read_text())
    assert truth["label_origin_error_mm"] < 0.03, "centre refinement puts the labels on the true centre"
    cost = summary["configuration"]["led"]
    collecting = [r for r in records if r["collected_insertion"] is not None]
    assert cost["final"] and cost["cycles"] == len(collecting) == 3 and cost["trainings"] == 1
    assert cost["cycles_cell_s"] == pytest.approx(sum(r["cycle_time_s"] for r in collecting), abs=0.2)
    assert 0 < cost["training_wall_s"] < 120

    again = run(tiny_recipe, workspace, insertions=2, seed=1)
    assert all(r["servo_used"] for r in again["records"]), "a restart uses the trained model at once"
    assert "training_started" not in events_of(workspace)


@pytest.mark.slow
def test_a_corrupt_model_keeps_the_cell_on_spiral_search_and_loses_no_data(tiny_recipe: Path, tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    component = workspace / "led"
    (component / "models" / "broken").mkdir(parents=True)
    (component / "models" / "broken" / "model.pt").write_bytes(b"\x00garbage")
    (component / "servo.json").write_text(json.dumps({"enabled": True, "model": "models/broken/model.pt", "required_insertions": 3}))
    summary = run(tiny_recipe, workspace, insertions=1)
    assert summary["records"][0]["success"] and not summary["records"][0]["servo_used"]
    assert any("not a readable servocell model" in note for note in summary["notes"])
    assert (component / "models" / "broken" / "model.pt").read_bytes() == b"\x00garbage"


@pytest.mark.slow
def test_an_inconsistent_dataset_is_reported_and_left_alone(tiny_recipe: Path, tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    run(tiny_recipe, workspace, insertions=1)
    labels = workspace / "led" / "dataset" / "insertions" / "000000" / "labels.json"
    labels.write_text("{ truncated")
    summary = run(tiny_recipe, workspace, insertions=1, seed=1)
    assert summary["records"][0]["success"]
    assert summary["records"][0]["collected_insertion"] is None, "no collection on top of a broken dataset"
    assert any(str(labels) in note for note in summary["notes"])
    assert labels.read_text() == "{ truncated"


@pytest.mark.slow
def test_a_model_trained_on_collected_data_reduces_the_true_error_of_the_approach(
    trained_led: tuple[Path, Path], tmp_path: Path
) -> None:
    """End to end: labels from the cell's own insertions, a model trained on them, corrections from
    its predictions. Wrong signs or scales anywhere (labels, normalisation, error directions, least
    squares, the move) would leave the servoed position no closer to the hole than the approach."""
    recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    records = run(recipe, workspace, insertions=6, seed=5, initial_error_mm=0.8)["records"]
    assert all(r["success"] and r["servo_used"] and not r["servo_refused"] for r in records)
    initial = np.array([r["true_initial_error_mm"] for r in records])
    residual = np.array([r["residual_after_servo_mm"] for r in records])
    first_step = np.array([r["servo_iterations"][0]["correction_norm_mm"] for r in records])
    assert initial.mean() > 0.4, "the approach starts well away from the hole"
    assert np.all(residual < 0.5 * initial), f"initial {initial.round(3)} mm, after servoing {residual.round(3)} mm"
    assert residual.mean() < 0.3 * initial.mean()
    assert np.all(np.abs(first_step / initial - 1.0) < 0.4), "the first correction is about as long as the error"
