"""A board job's trainings: one queue, ordered by the spiral time each model would save, one at a
time on a small machine, and a failed training never stalls the ones behind it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import py_trees
import pytest
from py_trees.common import Status

from behaviors.training_gate import TrainingGate
from core.training import TrainingOutcome
from core.training_queue import TrainingQueue, auto_training_slots
from tests.learning_helpers import ScriptedSupervisor, add_insertions, make_context
from tests.sim_helpers import sim_backend

SPIRAL_S = {"ph": 20.0, "led": 40.0, "c1": 30.0}


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


def gates_sharing(queue: TrainingQueue, tmp_path: Path) -> tuple[py_trees.behaviour.Behaviour, dict[str, ScriptedSupervisor]]:
    """Three components' gates beside each other in one tree, all with their data in, one queue."""
    gates, trainers = [], {}
    for name, seconds in SPIRAL_S.items():
        _, recipe, plan = sim_backend("led")
        recipe = recipe.model_copy(update={"name": name})
        context = make_context(tmp_path / name, recipe, plan)
        context.training_queue = queue
        add_insertions(context, recipe.collection.insertions)
        queue.observe_spiral_search(name, seconds)
        gate = TrainingGate(f"TrainingGate[{name}]")
        gate.setup(servo=context)
        gates.append(gate)
        trainers[name] = context.trainer  # type: ignore[assignment]
    root = py_trees.composites.Parallel("Learning", policy=py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=False), children=gates)
    return root, trainers


def training(trainers: dict[str, ScriptedSupervisor]) -> list[str]:
    return [name for name, trainer in trainers.items() if trainer.running]


def finish(trainer: ScriptedSupervisor, tmp_path: Path, ok: bool) -> None:
    trainer.outcome = (TrainingOutcome(True, tmp_path / "m", {"val_rmse_mm": 9.0}, "") if ok
                       else TrainingOutcome(False, tmp_path / "m", None, "training exited with code 1"))


def test_trainings_run_one_at_a_time_costliest_spiral_first(tmp_path: Path) -> None:
    root, trainers = gates_sharing(TrainingQueue(slots=1), tmp_path)
    started: list[str] = []
    root.tick_once()  # every gate joins the queue in this tick; none starts before all are in line
    assert training(trainers) == []
    for _ in range(len(SPIRAL_S)):
        root.tick_once()
        assert root.status == Status.RUNNING
        assert len(training(trainers)) == 1, f"one training at a time: {training(trainers)}"
        current = training(trainers)[0]
        started.append(current)
        waiting = [gate.feedback_message for gate in root.children if "waiting to train" in gate.feedback_message]
        assert len(waiting) == len(SPIRAL_S) - len(started), waiting
        finish(trainers[current], tmp_path, ok=True)
        root.tick_once()  # its gate judges it (more data needed) and frees the slot
        assert len(training(trainers)) <= 1
    assert started == ["led", "c1", "ph"]


def test_a_failed_training_frees_its_slot_for_the_next(tmp_path: Path) -> None:
    root, trainers = gates_sharing(TrainingQueue(slots=1), tmp_path)
    root.tick_once()
    root.tick_once()
    assert training(trainers) == ["led"]
    finish(trainers["led"], tmp_path, ok=False)
    root.tick_once()
    root.tick_once()
    assert training(trainers) == ["c1"], "the crash of one training does not stall the queue"
    assert trainers["led"].started == [10], "the failed one waits for more data before it asks again"


def test_a_machine_with_more_slots_trains_several_at_once(tmp_path: Path) -> None:
    root, trainers = gates_sharing(TrainingQueue(slots=2), tmp_path)
    root.tick_once()
    root.tick_once()
    assert sorted(training(trainers)) == ["c1", "led"]


def test_slots_follow_the_machine() -> None:
    assert auto_training_slots(cores=2, cuda=False) == 1
    assert auto_training_slots(cores=16, cuda=False) == 4
    assert auto_training_slots(cores=2, cuda=True) == 2
