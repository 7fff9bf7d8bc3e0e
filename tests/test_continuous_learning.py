"""End to end on a tiny configuration: servoing on, a shift, the monitor declares drift, servoing off,
new data, a model validated on the new insertions only, servoing back on; no insertion lost."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from typer.testing import CliRunner

from cell.cli import app
from tests.conftest import SIM_CELL
from tests.test_autonomy import TINY

# The tiny model servoes poorly (it is trained for one epoch on 24 crops), so this monitor, which
# allows no offset at all, must declare drift after three servoed insertions: what is tested here
# is the reaction, end to end. The rule itself is tested in test_drift.py, its numbers on the
# full configuration are in the README.
STRICT_MONITOR = {"window": 3, "min_observations": 3, "max_mean_offset_mm": 0.001, "recollect_insertions": 1}


def test_drift_switches_servoing_off_relearns_on_new_data_and_switches_it_back_on(
    write_recipe: Callable[..., Path], tmp_path: Path
) -> None:
    # corrections the poor model may make are bounded so that the spiral (1.5 mm) still covers the hole
    servo = {**TINY["servo"], "max_correction_mm": 0.5}
    recipe = write_recipe("led", {**TINY, "servo": servo, "monitor": STRICT_MONITOR})
    workspace = tmp_path / "ws"
    result = CliRunner().invoke(app, [
        "run", str(recipe), "--cell", str(SIM_CELL), "--insertions", "16", "--initial-error-mm", "0.3",
        "--workspace", str(workspace), "--shift", "lighting@6",
    ])
    assert result.exit_code == 0, result.output
    run_dir = next((workspace / "led" / "runs").iterdir())
    records = json.loads((run_dir / "summary.json").read_text())["records"]
    assert all(r["success"] for r in records), "drift never costs an insertion: spiral search catches every one"

    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    names = [e["event"] for e in events]
    first_on = names.index("servo_enabled")
    drift = names.index("drift_detected", first_on)
    back_on = names.index("servo_enabled", drift)
    assert "insertion_collected" in names[drift:back_on] and "training_started" in names[drift:back_on]
    detected = events[drift]
    assert detected["observations"] == 3 and detected["mean_offset_mm"] > 0.001 and detected["reason"].startswith("drift")
    assert detected["insertions"] == 3 and detected["required"] == 4

    servoed = [r["servo_used"] for r in records]
    first_servo = servoed.index(True)
    after_drift = first_servo + 3
    assert servoed[first_servo:after_drift] == [True] * 3
    assert not servoed[after_drift], "servoing is off from the cycle after the drift"
    assert True in servoed[after_drift:], "and back on once the new model passes the gate"

    metrics = json.loads((Path(events[back_on]["model_dir"]) / "metrics.json").read_text())
    assert metrics["validation_insertions"] == [3], "the new model is judged on the insertion collected after the drift"
    history = [h["event"] for h in json.loads((workspace / "led" / "servo.json").read_text())["history"]]
    assert history[:3] == ["servo_enabled", "drift_detected", "servo_enabled"]

    snapshots = (run_dir / "snapshots.jsonl").read_text()
    assert "servoing off, collecting 1 more" in snapshots, "the decision is visible in the tree snapshots"

    status = CliRunner().invoke(app, ["status", str(workspace)])
    assert status.exit_code == 0 and "led" in status.output and "on" in status.output
