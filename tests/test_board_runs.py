"""Board jobs in the simulated cell: one tree for every component, failure policies, resume, and a
board that keeps what was inserted on it."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from cell.running.backends import create_backend
from cell.running.board_records import job_board_records, job_cycle_records
from cell.running.job_report import split_lines
from cell.running.job_runner import JobOptions, JobRunner
from cell.running.runner import RunInterrupted
from cell.running.status import job_status
from core.board_job import load_board_job
from core.cell_config import load_cell_config
from core.crops import cut_crop, servo_views
from core.occlusion import check_insertion_order
from core.plan import plan_for
from core.workspace import Workspace
from tests.conftest import COMPONENTS, ROOT, SIM_CELL, SMALL_LEARNING, deep_update

JOB = ROOT / "configs" / "boards" / "five-components.yaml"


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture
def write_job(tmp_path: Path) -> Callable[..., Path]:
    def write(components: list[Path], **changes: Any) -> Path:
        data = {**yaml.safe_load(JOB.read_text()), "name": "test-board", "components": [str(p) for p in components], **changes}
        path = tmp_path / "job.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


def invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def job_summaries(workspace: Path, job: str = "test-board") -> list[dict[str, Any]]:
    paths = sorted((workspace / "_jobs" / job / "runs").glob("*/summary.json"), key=lambda p: p.parent.name)
    return [json.loads(path.read_text()) for path in paths]


def small_recipe(tmp_path: Path, component: str) -> Path:
    path = tmp_path / f"{component}.yaml"
    path.write_text(yaml.safe_dump(deep_update(yaml.safe_load((COMPONENTS / f"{component}.yaml").read_text()), SMALL_LEARNING)))
    return path


@pytest.mark.slow
def test_one_tree_servoes_one_component_while_another_collects(
    trained_led: tuple[Path, Path], write_job: Callable[..., Path], tmp_path: Path
) -> None:
    led_recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    job = write_job([led_recipe, small_recipe(tmp_path, "c1")])
    invoke("run", str(job), "--cell", str(SIM_CELL), "--boards", "1", "--initial-error-mm", "0.3", "--workspace", str(workspace))
    [summary] = job_summaries(workspace)
    records = job_cycle_records(Path(summary["run_dir"]))
    assert "records" not in summary, "the records are the event log's; the summary holds their aggregate"
    [led], [c1] = records["led"], records["c1"]
    assert led["success"] and led["servo_used"] and led["collected_insertion"] is None
    assert c1["success"] and not c1["servo_used"] and c1["collected_insertion"] == 0
    assert "servo" in led["phase_s"] and "collect" not in led["phase_s"] and "collect" in c1["phase_s"]
    assert led["phases"][0]["start_s"] + sum(led["phase_s"].values()) <= c1["phases"][0]["start_s"], "the LED's cycle, then the C1's"
    split = split_lines(["led", "c1"], records)
    assert [line.split()[0] for line in split[1:]] == ["servoed", "led"], "the split's table: the servoed LED alone"
    [board] = job_board_records(Path(summary["run_dir"]))
    assert summary["last_board"] == board and summary["boards_recorded"] == 1
    assert board["complete"] and board["servoed"] == ["led"] and summary["sim_truth"]["dropped_parts"] == 0
    lines = (Path(summary["run_dir"]) / "snapshots.jsonl").read_text().splitlines()
    names = [node["name"] for node in json.loads(lines[0])["nodes"]]
    assert {"Job[test-board]", "Cycle[led]", "Cycle[c1]", "TrainingGate[led]", "TrainingGate[c1]"} <= set(names)
    keys = {change["key"] for line in lines[1:] for change in json.loads(line)["blackboard"]}
    assert "/led/cycle/servo_iterations" in keys and "/c1/cycle/collected_insertion" in keys and "/led/cycle/phases" in keys
    assert not any(key.startswith("/cycle/") for key in keys), "every cycle key lives under its component"
    watched = [json.loads(line)["components"] for line in lines[1:] if "components" in json.loads(line)]
    assert watched[-1]["led"]["servoing"] is True and watched[-1]["c1"]["servoing"] is False


@pytest.mark.parametrize(
    ("policy", "boards_run", "second_outcome", "complete"),
    [("skip", 2, "grasp_failed", True), ("stop_board", 2, "not_attempted", True), ("stop_job", 1, "not_attempted", False)],
)
def test_a_component_that_fails_for_good_is_handled_by_the_jobs_policy(
    policy: str, boards_run: int, second_outcome: str, complete: bool,
    write_job: Callable[..., Path], write_cell: Callable[..., Path], tmp_path: Path,
) -> None:
    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 1.0}}})  # every feeder is empty
    job = write_job([COMPONENTS / "ph.yaml", COMPONENTS / "led.yaml"], on_component_failure=policy)
    workspace = tmp_path / "ws"
    invoke("run", str(job), "--cell", str(cell), "--boards", "2", "--no-learning", "--no-snapshots", "--workspace", str(workspace))
    [summary] = job_summaries(workspace)
    boards = job_board_records(Path(summary["run_dir"]))
    assert len(boards) == summary["boards_recorded"] == boards_run and summary["complete"] is complete
    assert summary["stopped_by_policy"] == (None if policy == "skip" else policy)
    for board in boards:
        assert board["components"]["ph"]["outcome"] == "grasp_failed"
        assert board["components"]["led"]["outcome"] == second_outcome
        assert not board["complete"] and board["stopped"] == (None if policy == "skip" else policy)
    assert "test-board" in invoke("status", str(workspace))
    state = job_status(workspace / "_jobs" / "test-board").state
    assert state == "done" if complete else state.startswith("stopped: a component failed for good")


def test_an_interrupted_job_resumes_on_the_board_it_left_with_what_is_on_it(write_job: Callable[..., Path], tmp_path: Path) -> None:
    job_path = write_job([COMPONENTS / "ph.yaml", COMPONENTS / "led.yaml"], boards=2)
    job, recipes = load_board_job(job_path)
    workspace = tmp_path / "ws"

    def operator_stops(board: int, name: str, record: dict[str, Any]) -> None:
        if (board, name) == (1, "ph"):
            raise KeyboardInterrupt

    runner = JobRunner(job, job_path, recipes, load_cell_config(SIM_CELL), SIM_CELL, Workspace(workspace),
                       JobOptions(learning=False, record_snapshots=False), on_component=operator_stops)
    with pytest.raises(RunInterrupted):
        runner.run()
    [first] = job_summaries(workspace)
    assert first["boards_recorded"] == 1 and first["interrupted"] and not first["complete"]
    assert first["board_in_progress"]["board"] == 1 and first["board_in_progress"]["components"]["ph"]["outcome"] == "inserted"
    assert job_status(workspace / "_jobs" / "test-board").state == "interrupted (resumable)"
    assert job_status(workspace / "_jobs" / "test-board").boards == "1/2, board 1 has ph"

    invoke("run", str(job_path), "--cell", str(SIM_CELL), "--no-learning", "--no-snapshots", "--workspace", str(workspace))
    _, second = job_summaries(workspace)
    assert second["resumed_from"] == first["run_dir"] and second["first_board"] == 1 and second["complete"]
    [board] = job_board_records(Path(second["run_dir"]))
    assert board["board"] == 1 and board["complete"]
    assert board["components"]["ph"]["outcome"] == "already_on_board" and board["components"]["led"]["outcome"] == "inserted"
    records = job_cycle_records(Path(second["run_dir"]))
    assert "ph" not in records and len(records["led"]) == 1 and second["aggregate"]["ph"]["insertions"] == 0
    events = [json.loads(line) for line in (Path(second["run_dir"]) / "events.jsonl").read_text().splitlines()]
    assert {"event": "board_started", "board": 1, "already_on_board": ["ph"]}.items() <= next(
        e for e in events if e["event"] == "board_started").items()
    assert job_status(workspace / "_jobs" / "test-board").state == "done"
    assert "test-board" in invoke("status", str(workspace))


@pytest.mark.slow
def test_the_sim_keeps_inserted_parts_on_the_board_and_the_order_check_agrees_with_what_it_renders() -> None:
    """A neighbour that the controller's geometric check says hides part of a crop does change that
    crop in the render, and one it says does not, does not."""
    job, recipes = load_board_job(JOB)
    cell = load_cell_config(SIM_CELL).model_copy(update={"board": job.board})
    backend = create_backend(cell, SIM_CELL, recipes, np.random.default_rng(0), whole_board=True)
    backend.connect()
    by_name = {recipe.name: recipe for recipe in recipes.values()}

    def crops(component: str, on_board: list[str]) -> dict[str, np.ndarray]:
        recipe = by_name[component]
        plan = plan_for(recipe, cell)
        views = servo_views(cell, recipe, plan)
        backend.move_linear(plan.above_hole)
        backend._rng, backend._render_rng = np.random.default_rng(1), np.random.default_rng(2)  # the same board and noise
        backend.load_board(on_board)
        frames = backend.capture(views.windows)
        return {name: cut_crop(frame, views.cameras[name], views.crops[name]).astype(int) for name, frame in frames.items()}

    for component, neighbour in [("led", "dsub"), ("led", "c2"), ("ph", "dsub"), ("c1", "dsub"), ("c2", "led")]:
        flagged = {problem.message.split("camera '")[1].split("'")[0]
                   for problem in check_insertion_order(Path("job.yaml"), [by_name[neighbour], by_name[component]], cell)}
        empty, populated = crops(component, []), crops(component, [neighbour])
        for camera in empty:
            changed = int((np.abs(empty[camera] - populated[camera]) > 30).sum())
            assert (changed > 0) == (camera in flagged), (component, neighbour, camera, changed, flagged)
    assert not check_insertion_order(JOB, list(recipes.values()), cell), "the shipped order hides nothing"
