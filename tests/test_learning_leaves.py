"""The training gate's decisions and the servo leaf's refusal of large corrections."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.continuous_servo import ContinuousServo
from behaviors.servo import VisualServo
from behaviors.training_gate import TrainingGate
from core.backend_worker import BackendWorker
from core.geometry import MM
from core.servo_geometry import stop_below_mm
from core.training import TrainingOutcome
from tests.conftest import sim_cell_copy
from tests.learning_helpers import FixedModel, ScriptedSupervisor, add_insertions, make_context
from tests.sim_helpers import sim_backend


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


def writer(*names: str) -> py_trees.blackboard.Client:
    client = py_trees.blackboard.Client(name="test")
    for name in names:
        client.register_key(name, access=Access.WRITE)
    return client


def test_gate_trains_when_data_is_in_and_asks_for_more_when_not_good_enough(tmp_path: Path) -> None:
    _, recipe, plan = sim_backend("led")
    recipe = recipe.model_copy(update={"training": recipe.training.model_copy(update={"provisional_insertions": None})})  # no early model here
    context = make_context(tmp_path, recipe, plan)
    supervisor: ScriptedSupervisor = context.trainer  # type: ignore[assignment]
    gate = TrainingGate("TrainingGate")
    gate.setup(servo=context)
    add_insertions(context, 9)
    gate.tick_once()
    assert gate.status == Status.RUNNING and supervisor.started == [] and "collecting: 9/10" in gate.feedback_message
    add_insertions(context, 10)
    gate.tick_once()
    assert supervisor.started == [] and "waiting to train (place 1 in the queue" in gate.feedback_message
    gate.tick_once()
    assert supervisor.started == [10] and "training on 10" in gate.feedback_message
    gate.tick_once()
    assert supervisor.started == [10], "polls the running training, never starts a second"
    supervisor.outcome = TrainingOutcome(True, tmp_path / "m", {"val_rmse_mm": recipe.spiral.search_radius_mm}, "")  # no use even provisionally
    gate.tick_once()
    assert context.state.enabled is False
    assert context.state.required_insertions == 10 + recipe.collection.more_insertions
    assert context.required == 15 and context.needs_data
    add_insertions(context, 12)
    gate.tick_once()
    assert supervisor.started == [10]
    add_insertions(context, 15)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [10, 15]
    assert (tmp_path / "servo.json").is_file()


def test_gate_keeps_the_cell_on_spiral_search_after_a_training_crash(tmp_path: Path) -> None:
    _, recipe, plan = sim_backend("led")
    context = make_context(tmp_path, recipe, plan)
    supervisor: ScriptedSupervisor = context.trainer  # type: ignore[assignment]
    gate = TrainingGate("TrainingGate")
    gate.setup(servo=context)
    add_insertions(context, 10)
    gate.tick_once()
    supervisor.outcome = TrainingOutcome(False, tmp_path / "m", None, "training exited with code 1: boom")
    gate.tick_once()
    gate.tick_once()
    assert gate.status == Status.RUNNING and context.state.enabled is False
    assert context.state.last_training_failed_at == 10
    assert supervisor.started == [10], "no retry until more data arrives"
    assert context.state.history[-1]["event"] == "training_failed"


def run_servo(
    tmp_path: Path, y: float, val_rmse_mm: float | None = None, leaf_class: type[VisualServo] = VisualServo,
    cell: Path | None = None, with_search: bool = False, prior: bool = False,
) -> tuple[Status, VisualServo, Any, Any]:
    """With `val_rmse_mm`, the model's held-out error and the recipe's stop rule; else always n_iters."""
    sim, recipe, plan = sim_backend("led") if cell is None else sim_backend("led", cell)
    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda b: b.connect())
        worker.call(lambda b: (b.move_linear(plan.feeder_pick), b.gripper_close(), b.move_linear(plan.hover)))
        py_trees.blackboard.Blackboard.set(keys.APPROACH_START, plan.hover)  # as the tree's approach leaves it
        context = make_context(tmp_path, recipe, plan, model=FixedModel(y))
        context.state.val_rmse_mm = val_rmse_mm
        if prior:
            context.state.model = "models/prior-v1/model.pt"
            context.state.prior = {"version": 1, "model": context.state.model, "estimate_mm": val_rmse_mm}
        stop: dict[str, Any] = {} if val_rmse_mm is None else {"clearance_radius_mm": recipe.insertion_tolerance_mm / 2, "stop_sigmas": recipe.servo.stop_sigmas}
        if with_search:
            stop["search"] = recipe.spiral
        leaf = leaf_class("VisualServo", plan, n_iters=3, max_correction_mm=recipe.servo.max_correction_mm, **stop)
        leaf.setup(worker=worker, servo=context)
        for _ in range(100):
            leaf.tick_once()
            if leaf.status != Status.RUNNING:
                break
            worker.wait_for_activity(1.0)
        return leaf.status, leaf, plan, sim
    finally:
        worker.shutdown()


@pytest.mark.slow
def test_servo_refuses_a_correction_beyond_the_bound_and_hands_over_at_the_approach(tmp_path: Path) -> None:
    status, leaf, plan, sim = run_servo(tmp_path, y=0.5)  # half a crop width: 2.5 mm per camera
    assert status == Status.FAILURE and "refused" in leaf.feedback_message
    bb = py_trees.blackboard.Blackboard
    assert bb.get(keys.SERVO_REFUSED) is True
    scatter = 6 * sim._settings.arm.reached_std_m  # the arm ends its moves within its repeatability
    assert bb.get(keys.SEARCH_START) is plan.hover, "the search from the approach is the spiral a cycle without servoing runs"
    assert np.allclose(sim.true_tcp_pose().position, plan.hover.position, atol=scatter), "a refused correction is not executed"


@pytest.mark.slow
def test_a_correction_refused_after_the_arm_moved_hands_the_search_back_to_the_approach(tmp_path: Path) -> None:
    """The first correction is taken, the second would carry the arm beyond the bound: the spiral
    starts from the approach, where its guarantee holds, not from where the first correction left it."""
    status, leaf, plan, sim = run_servo(tmp_path, y=0.2)  # 1 mm per camera and iteration
    iterations = py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)
    assert status == Status.FAILURE and len(iterations) == 2 and iterations[-1]["refused"], iterations
    moved = float(np.linalg.norm(sim.tcp_pose().position - plan.hover.position))
    assert moved > 0.5 * MM, "the first correction was executed"
    assert py_trees.blackboard.Blackboard.get(keys.SEARCH_START) is plan.hover
    assert "spiral search from the approach" in leaf.feedback_message


@pytest.mark.slow
@pytest.mark.parametrize("prior", [False, True])
def test_after_the_prior_the_spiral_searches_as_from_an_approach_with_no_budget_and_no_fine_pass(tmp_path: Path, prior: bool) -> None:
    """A model of the component's own bounds where its aim can be wrong; the prior's estimate comes from
    other components: its search may not reject the part, nor spend hundreds of attempts at half the pitch."""
    status, _, plan, sim = run_servo(tmp_path, y=0.02, val_rmse_mm=0.3, with_search=True, prior=prior)
    assert status == Status.SUCCESS
    storage = py_trees.blackboard.Blackboard.storage
    if prior:
        assert storage.get(keys.SEARCH_BUDGET) is None and storage.get(keys.SEARCH_FINE_RADIUS) is None
    else:
        assert storage[keys.SEARCH_BUDGET] > 1.0 * MM and storage[keys.SEARCH_FINE_RADIUS] > 0.5 * MM
    # the stand-in model sees the same 0.1 mm per camera wherever the arm goes: a prior that does not
    # track the part hands the search back to the approach; a model of the component's own is trusted
    iterations = storage[keys.SERVO_ITERATIONS]
    assert (storage[keys.SEARCH_START] is plan.hover) is prior and bool(iterations[-1].get("not_tracking")) is prior


@pytest.mark.slow
def test_servo_moves_by_the_predicted_correction(tmp_path: Path) -> None:
    status, leaf, plan, sim = run_servo(tmp_path, y=0.02)  # 0.1 mm per camera and iteration
    assert status == Status.SUCCESS
    iterations = py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)
    assert len(iterations) == 3
    moved = sum(np.asarray(i["correction_mm"]) for i in iterations)
    scatter = 6 * sim._settings.arm.reached_std_m / MM  # each move ends within the arm's repeatability
    assert np.allclose((sim.true_tcp_pose().position - plan.hover.position) / MM, moved, atol=scatter)
    assert all(abs(q - 0.1) < 1e-6 for i in iterations for q in i["q_mm"].values())
    timing = sim._settings.time_model.camera_timing
    for iteration in iterations:  # every frame's exposure, as the camera gave it
        assert {name: c["exposure_s"] for name, c in iteration["cameras"].items()} == {
            name: pytest.approx(timing(name).exposure_s, abs=1e-6) for name in iteration["cameras"]}
        assert all(c["exposure_s"] > 0 for c in iteration["cameras"].values())


@pytest.mark.slow
def test_servo_stops_without_moving_once_the_correction_is_inside_what_the_first_spiral_point_covers(tmp_path: Path) -> None:
    _, recipe, _ = sim_backend("led")
    val_rmse_mm = 0.01
    stop_mm = stop_below_mm(recipe.insertion_tolerance_mm / 2, val_rmse_mm, recipe.servo.stop_sigmas)
    assert stop_mm > 0.03
    status, leaf, plan, sim = run_servo(tmp_path, y=0.003, val_rmse_mm=val_rmse_mm)  # 0.015 mm per camera
    assert status == Status.SUCCESS and leaf.feedback_message.startswith("stopped at iteration 1")
    iterations = py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)
    assert len(iterations) == 1 and iterations[0]["stopped_below_mm"] == round(stop_mm, 5) and "move_s" not in iterations[0]
    assert np.allclose(sim.true_tcp_pose().position, plan.hover.position, atol=6 * sim._settings.arm.reached_std_m), "no move"
    assert py_trees.blackboard.Blackboard.get(keys.SEARCH_START).position == pytest.approx(sim.tcp_pose().position, abs=1e-5)


@pytest.mark.slow
def test_servo_goes_on_while_the_correction_is_larger_than_the_stop(tmp_path: Path) -> None:
    status, leaf, _, _ = run_servo(tmp_path, y=0.02, val_rmse_mm=0.01)  # 0.1 mm per camera: outside the stop
    assert status == Status.SUCCESS and len(py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)) == 3


def test_the_stop_shrinks_with_the_models_error_and_vanishes_for_a_poor_model() -> None:
    assert stop_below_mm(0.1, 0.01, 3.0) == pytest.approx(0.07)
    assert stop_below_mm(0.1, 0.02, 3.0) < stop_below_mm(0.1, 0.01, 3.0)
    assert stop_below_mm(0.1, 0.05, 3.0) == 0.0


@pytest.mark.slow
def test_continuous_servo_captures_while_moving_and_applies_each_correction_to_the_pose_at_its_exposure(tmp_path: Path) -> None:
    tmp_path.mkdir(parents=True, exist_ok=True)
    resting = sim_cell_copy(tmp_path / "resting.yaml", {"backend": {"time_model": {"capture_settle_s": 0.096, "charge_compute_time": False}}})
    status, leaf, plan, sim = run_servo(tmp_path, y=0.02, leaf_class=ContinuousServo, cell=resting)  # 0.1 mm per camera from wherever it is
    assert status == Status.SUCCESS
    iterations = py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)
    assert [i["while_moving"] for i in iterations] == [False, True, True]
    trigger_s = sim._settings.time_model.camera_timing("cam_left").trigger_latency_s
    assert iterations[0]["settle_s"] > trigger_s + 0.05, "the first capture waits for the arm to rest after the approach"
    assert all(i["settle_s"] <= trigger_s + 1e-9 for i in iterations[1:]), "the later ones do not wait for the arm to come to rest"
    reference = np.asarray(iterations[0]["tcp_after_mm"]) - np.asarray(iterations[0]["correction_mm"])  # at rest
    for before, i in zip(iterations, iterations[1:], strict=False):
        exposed = np.asarray(i["cameras"]["cam_left"]["tcp_at_exposure_mm"])
        heading_for = np.asarray(before["tcp_after_mm"])
        assert 0.0 < float(np.linalg.norm(heading_for - exposed)) < float(np.linalg.norm(heading_for - reference)), "exposed on the way"
        assert np.allclose(i["tcp_after_mm"], exposed + np.asarray(i["correction_mm"]), atol=2e-5)
        reference = exposed
    search_start = py_trees.blackboard.Blackboard.get(keys.SEARCH_START)
    assert np.allclose(search_start.position / MM, iterations[-1]["tcp_after_mm"], atol=1e-5)
    assert np.allclose(sim.true_tcp_pose().position, search_start.position, atol=6 * sim._settings.arm.reached_std_m), "arrived"
    continuous_s = sim.now()
    _, _, _, stop_and_go = run_servo(tmp_path / "stop-and-go", y=0.02, cell=resting)
    assert continuous_s < stop_and_go.now(), "the captures overlap the moves"


@pytest.mark.slow
def test_continuous_servo_stops_once_a_capture_on_the_way_agrees_with_the_target(tmp_path: Path) -> None:
    status, leaf, _, _ = run_servo(tmp_path, y=0.003, val_rmse_mm=0.01, leaf_class=ContinuousServo)
    assert status == Status.SUCCESS and leaf.feedback_message.startswith("stopped at iteration 1")
    status, leaf, _, sim = run_servo(tmp_path / "b", y=0.02, val_rmse_mm=0.01, leaf_class=ContinuousServo)
    iterations = py_trees.blackboard.Blackboard.get(keys.SERVO_ITERATIONS)
    assert status == Status.SUCCESS and len(iterations) == 3 and "stopped_below_mm" not in iterations[-1], "each estimate 0.1 mm on: never agrees"


@pytest.mark.slow
def test_continuous_servo_refuses_a_correction_beyond_the_bound(tmp_path: Path) -> None:
    status, leaf, plan, sim = run_servo(tmp_path, y=0.5, leaf_class=ContinuousServo)
    assert status == Status.FAILURE and "refused" in leaf.feedback_message
    assert np.allclose(sim.true_tcp_pose().position, plan.hover.position, atol=6 * sim._settings.arm.reached_std_m)
