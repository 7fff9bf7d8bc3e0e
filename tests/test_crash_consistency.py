"""Crash consistency, proven by killing `cell run` in every phase (the short version of
`cell-bench kills`), and the invariants' checker shown to catch each kind of damage."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmarks.kill_harness import PHASES, check_invariants, quick_recipe, run_kill_harness
from core.servo_state import ServoState
from tests.conftest import COMPONENTS, SIM_CELL


@pytest.fixture(scope="module")
def killed_workspace(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("kills")
    recipe = quick_recipe(COMPONENTS / "led.yaml", root / "quick-led.yaml")
    report = run_kill_harness(recipe, SIM_CELL, root / "ws", kills=len(PHASES), seed=1)
    return root / "ws" / "led", report.as_dict()


@pytest.mark.slow
def test_a_kill_in_every_phase_leaves_every_invariant_and_the_next_run_goes_on(killed_workspace: tuple[Path, dict]) -> None:
    component_dir, report = killed_workspace
    assert report["violations"] == []
    assert report["final_run_ok"]
    assert set(report["by_phase"]) == set(PHASES), f"every phase was reached before its kill: {report}"
    assert len(list((component_dir / "dataset" / "insertions").iterdir())) >= 2, "collections were committed"
    assert list((component_dir / "models").iterdir()), "trainings ran"


@pytest.fixture
def damaged(killed_workspace: tuple[Path, dict], tmp_path: Path) -> Path:
    copy = tmp_path / "led"
    shutil.copytree(killed_workspace[0], copy)
    assert check_invariants(copy) == []
    return copy


def test_the_checker_catches_an_unreadable_servo_state(damaged: Path) -> None:
    (damaged / "servo.json").write_text('{"enabled": tr')
    assert any("servo.json does not parse" in p for p in check_invariants(damaged))


def test_the_checker_catches_a_model_that_is_not_there(damaged: Path) -> None:
    # a kill during the first servo.json write leaves none (and a consistent workspace): start from the default state
    state = ServoState.load(damaged, default_required=3)
    state.model = "models/gone/model.pt"
    state.save(damaged)
    assert json.loads((damaged / "servo.json").read_text())["model"] == "models/gone/model.pt"
    assert any("names models/gone/model.pt, which does not exist" in p for p in check_invariants(damaged))


def test_the_checker_catches_a_lost_crop(damaged: Path) -> None:
    crop = next((damaged / "dataset" / "insertions").glob("*/*.png"))
    crop.unlink()
    assert any("crops missing" in p for p in check_invariants(damaged))


def test_the_checker_catches_a_finished_cycle_missing_from_the_summary(damaged: Path) -> None:
    run = next(p for p in sorted((damaged / "runs").iterdir()) if (p / "summary.json").exists())
    with (run / "events.jsonl").open("a") as log:
        log.write(json.dumps({"event": "cycle_finished", "index": 999}) + "\n")
    assert any("finished cycles [999] are missing" in p for p in check_invariants(damaged))


def test_the_checker_catches_a_part_counted_twice(damaged: Path) -> None:
    runs = [p for p in sorted((damaged / "runs").iterdir()) if (p / "summary.json").exists()]
    claimed = next(
        (run, r["collected_insertion"]) for run in runs for r in json.loads((run / "summary.json").read_text())["records"]
        if r.get("collected_insertion") is not None
    )
    other = next(run for run in runs if run != claimed[0])
    summary = json.loads((other / "summary.json").read_text())
    summary["records"].append({**summary["records"][-1], "index": summary["records"][-1]["index"] + 1,
                               "collected_insertion": claimed[1]} if summary["records"] else {"index": 0, "collected_insertion": claimed[1]})
    (other / "summary.json").write_text(json.dumps(summary))
    assert any(f"insertions [{claimed[1]}] are counted by more than one cycle" in p for p in check_invariants(damaged))


def test_a_restart_brings_an_index_left_behind_by_a_crash_up_to_date(damaged: Path) -> None:
    index_path = damaged / "dataset" / "index.json"
    index = json.loads(index_path.read_text())
    index["insertions"] = index["insertions"][:-1]  # killed between the rename and the index rewrite
    index_path.write_text(json.dumps(index))
    assert check_invariants(damaged) == []
    assert json.loads(index_path.read_text())["insertions"] == sorted(int(p.name) for p in (damaged / "dataset" / "insertions").iterdir())
