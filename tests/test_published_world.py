"""The shipped default, end to end: a run in the published world names its tolerance set and records
whether each part could go in; after servoing, a part that cannot go in is rejected within the
search budget, in seconds, not after the whole spiral."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.conftest import COMPONENTS, PUBLISHED_CELL, cell_command


def test_a_spiral_run_in_the_published_world_names_its_set_and_the_parts_that_could_go_in(tmp_path: Path) -> None:
    summary = cell_command("run", str(COMPONENTS / "dsub.yaml"), "--cell", str(PUBLISHED_CELL), "--insertions", "2",
                           "--initial-error-mm", "0.3", "--workspace", str(tmp_path / "ws"), "--no-learning", "--no-snapshots")
    assert summary["tolerances"] == "published" and summary["profile"] == "paper-2023"
    records = summary["records"]
    assert all(r["part_insertable"] is True for r in records if r["outcome"] != "grasp_failed")
    assert all(r["success"] for r in records if r["part_insertable"])
    for record in records:  # the truth's success region, seen from the approach where these unservoed searches start
        region = record["truth_success_region"]
        if record["part_insertable"]:
            assert 0 < region["width_mm"] <= region["length_mm"]
            assert region["from_centre_mm"] == pytest.approx(record["true_initial_error_mm"], abs=2e-4)
        else:
            assert region is None


@pytest.mark.slow
def test_after_servoing_a_part_that_cannot_go_in_is_rejected_within_the_budget(
    trained_led: tuple[Path, Path], write_cell: Callable[..., Path], tmp_path: Path
) -> None:
    recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    shutil.rmtree(workspace / "led" / "runs", ignore_errors=True)
    # leads bent far beyond the LED's 0.1 mm clearance: most parts cannot go in anywhere
    cell = write_cell({"backend": {"uncertainty": {"lead_tip_std_mm": {"led": 0.4}, "grasp_failure_probability": 0.0}}})
    summary = cell_command("run", str(recipe), "--cell", str(cell), "--insertions", "4", "--initial-error-mm", "0.5",
                           "--seed", "3", "--workspace", str(workspace), "--no-snapshots")
    records = summary["records"]
    hopeless = [r for r in records if r["part_insertable"] is False]
    assert hopeless, "the bent leads left every part insertable: the test would check nothing"
    for record in hopeless:
        assert record["servo_used"] and not record["success"] and record["outcome"] == "rejected"
        assert "servoed budget" in record["failure_reason"]
        # the budget follows the model's held-out error (this small test model's is ~0.1 mm): a few hundred
        # attempts at most, against the whole spiral's 1159 (some 190 s of cell time)
        assert record["attempts"] < 400 and record["rejected_after_s"] < 60.0
    for record in records:
        if record["part_insertable"] and record["servo_used"] and not record["servo_refused"]:
            assert record["success"], record["failure_reason"]
