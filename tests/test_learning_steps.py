"""The learning leaves after an insertion (centre refinement, collection, drift monitor), ticked alone
against the real simulator, and the rule that a failed learning step never undoes an insertion."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Access, Status
from typer.testing import CliRunner

from behaviors import keys
from behaviors.collect import CollectData, RefineCenter, nearest_neighbour_order
from behaviors.monitor import MonitorServo
from behaviors.spiral_search import SpiralSearch
from cell.cli.main import app
from core.backend_worker import BackendWorker
from core.geometry import MM, Pose
from core.servo_state import FINAL, PROVISIONAL, provisional_limit_mm
from sim.backend import SimBackend
from sim.recording import TRUTH_FILE
from tests.conftest import SIM_CELL
from tests.learning_helpers import FixedModel, add_insertions, make_context
from tests.sim_helpers import sim_backend


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture
def cycle() -> py_trees.blackboard.Client:
    client = py_trees.blackboard.Client(name="test")
    for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
        client.register_key(key, access=Access.WRITE)
        client.set(key, default)
    return client


@pytest.fixture
def inserted(write_cell: Callable[..., Path], cycle: py_trees.blackboard.Client) -> Iterator[tuple[SimBackend, Any, Any, BackendWorker]]:
    """A LED inserted by spiral search from the nominal hole (INSERTED_AT on the blackboard)."""
    yield from led_inserted(write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}), cycle)


def led_inserted(cell: Path, cycle: py_trees.blackboard.Client) -> Iterator[tuple[SimBackend, Any, Any, BackendWorker]]:
    """A LED inserted by spiral search from the nominal hole in `cell`, its backend worker running until closed."""
    sim, recipe, plan = sim_backend("led", cell)
    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda b: b.connect())
        worker.call(lambda b: (b.move_linear(plan.feeder_pick), b.gripper_close(), b.move_linear(plan.hover)))
        cycle.set(keys.SEARCH_START, plan.hover)
        spiral = SpiralSearch("SpiralSearch", plan, recipe.spiral)
        spiral.setup(worker=worker)
        assert tick(spiral, worker) == Status.SUCCESS
        yield sim, recipe, plan, worker
    finally:
        worker.shutdown()


def tick(leaf: py_trees.behaviour.Behaviour, worker: BackendWorker, until: Callable[[], bool] | None = None) -> Status:
    for _ in range(20000):
        leaf.tick_once()
        if leaf.status != Status.RUNNING or (until is not None and until()):
            return leaf.status
        worker.wait_for_activity(1.0)
    raise AssertionError(f"{leaf.name} did not finish")


def test_refine_center_labels_from_the_centre_of_the_success_region(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client
) -> None:
    sim, recipe, plan, worker = inserted
    truth = sim.truth_recorder(plan)
    success_point = np.asarray(cycle.get(keys.INSERTED_AT))
    collection = recipe.collection
    leaf = RefineCenter(
        "RefineCenter", plan, recipe.insertion_tolerance_mm, collection.refine_steps, first_steps=collection.refine_first_steps
    )
    leaf.setup(worker=worker)
    assert tick(leaf, worker) == Status.SUCCESS and leaf.feedback_message.startswith("centre ")
    centre = np.asarray(cycle.get(keys.LABEL_ORIGIN))
    refined_error, spiral_error = truth.error_mm(centre), truth.error_mm(success_point)
    assert refined_error is not None and spiral_error is not None
    # 4 halvings of the 0.2 mm reach place each edge of the last two chords to 12 um, between probes located by the
    # arm's reported pose; the spiral's point may be anywhere in the clearance
    assert refined_error < 0.015, f"refined centre {refined_error:.4f} mm from the truth (spiral point {spiral_error:.4f} mm)"
    # the first chord coarse (1 halving), a probe at the tolerance only on a side where every halving went in:
    # 2 x (1 + 4 + 4) = 18 and one such probe per side at most, where five halvings on every chord took 36
    probes = int(leaf.feedback_message.split(" after ")[1].split()[0])
    assert 18 <= probes <= 24, leaf.feedback_message


def test_refine_center_off_keeps_the_spiral_point_and_without_an_insertion_fails(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client
) -> None:
    _, recipe, plan, worker = inserted
    off = RefineCenter("RefineCenter", plan, recipe.insertion_tolerance_mm, steps=5, enabled=False)
    off.setup(worker=worker)
    assert tick(off, worker) == Status.SUCCESS
    assert np.array_equal(cycle.get(keys.LABEL_ORIGIN), cycle.get(keys.INSERTED_AT))
    cycle.set(keys.INSERTED_AT, None)
    on = RefineCenter("RefineCenter", plan, recipe.insertion_tolerance_mm, steps=5)
    on.setup(worker=worker)
    assert tick(on, worker) == Status.FAILURE
    assert cycle.get(keys.FAILURE_REASON) == "RefineCenter: no successful insertion to refine"


def collector(recipe: Any, plan: Any, worker: BackendWorker, tmp_path: Path, samples: int) -> tuple[CollectData, Any]:
    small = recipe.model_copy(update={"collection": recipe.collection.model_copy(update={"samples_per_insertion": samples})})
    context = make_context(tmp_path, small, plan)
    leaf = CollectData("CaptureAndLabel", plan)
    leaf.setup(worker=worker, servo=context)
    return leaf, context


@pytest.mark.slow
def test_collection_commits_one_insertion_labelled_where_the_arm_came_to_rest_and_puts_the_part_back(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    sim, recipe, plan, worker = inserted
    cycle.set(keys.LABEL_ORIGIN, cycle.get(keys.INSERTED_AT))
    leaf, context = collector(recipe, plan, worker, tmp_path, samples=12)
    assert tick(leaf, worker) == Status.SUCCESS, leaf.feedback_message
    assert context.dataset.insertion_ids() == [0] and cycle.get(keys.COLLECTED) == 0
    labels = context.dataset.labels(0)
    assert len(labels["samples"]) == 12 * len(context.crops)
    assert "part re-inserted" in leaf.feedback_message
    assert all(sample["capture"]["labelled_from"] == "pose_at_rest" for sample in labels["samples"])
    # against where the tool really was mid-exposure: one camera's errors share the label origin's error, and
    # what scatters about it is the encoders' 2 um and the ring-down left after the settle, not the arm's
    # repeatability (8.3 um per axis), which labels naming where the arm was sent carried
    sim.truth_recorder(plan).write_label_truth(tmp_path, labels, context.crops)
    truth = json.loads((tmp_path / TRUTH_FILE).read_text())
    for camera in context.crops:
        errors = [sample["q_mm"] - true["q_true_mm"] for sample, true in zip(labels["samples"], truth["samples"], strict=True)
                  if sample["camera"] == camera]
        assert len(errors) == 12 and float(np.std(errors)) < 0.005, (camera, np.round(errors, 4))


@pytest.mark.slow
def test_a_preempted_collection_leaves_nothing_in_the_dataset(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    _, recipe, plan, worker = inserted
    cycle.set(keys.LABEL_ORIGIN, cycle.get(keys.INSERTED_AT))
    leaf, context = collector(recipe, plan, worker, tmp_path, samples=20)
    pending = context.dataset.root / ".pending-000000"
    tick(leaf, worker, until=lambda: leaf.feedback_message == "sample 5/20")
    assert leaf.status == Status.RUNNING
    assert len(list(pending.glob("*.png"))) >= 2 * len(context.crops), "crops were being written when it was preempted"
    leaf.stop(Status.INVALID)
    worker.call(lambda _: None)  # the backend thread has finished the sample it was taking
    assert not pending.exists() and list(context.dataset.root.glob(".pending-*")) == []
    assert context.dataset.insertion_ids() == [] and cycle.get(keys.COLLECTED) is None


def monitored(tmp_path: Path, cycle: py_trees.blackboard.Client, stage: str = FINAL) -> tuple[MonitorServo, Any, Any]:
    _, recipe, plan = sim_backend("led")
    context = make_context(tmp_path, recipe, plan, model=FixedModel(0.0))
    context.state.val_rmse_mm, context.state.stage = 0.01, stage
    leaf = MonitorServo("MonitorServo", plan)
    leaf.setup(servo=context)
    return leaf, context, plan


def servoed_insertion(
    cycle: py_trees.blackboard.Client, plan: Any, offset_mm: float, attempts: int, approach_offset_mm: float | None = None
) -> None:
    """A servoed insertion `offset_mm` from where the spiral started and, when given, `approach_offset_mm`
    from where the arm first came (before servoing)."""
    inserted = plan.hover.position + plan.basis[0] * offset_mm * MM
    cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1}])
    cycle.set(keys.SEARCH_START, plan.hover)
    cycle.set(keys.APPROACH_START, None if approach_offset_mm is None else plan.hover.with_position(inserted - plan.basis[1] * approach_offset_mm * MM))
    cycle.set(keys.INSERTED_AT, inserted)
    cycle.set(keys.ATTEMPTS, attempts)


def test_monitor_watches_servoed_insertions_and_switches_servoing_off_on_drift(
    tmp_path: Path, cycle: py_trees.blackboard.Client
) -> None:
    leaf, context, plan = monitored(tmp_path, cycle)
    cycle.set(keys.SERVO_ITERATIONS, None)
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS and leaf.feedback_message == "no servoing this cycle" and context.state.monitor == []
    for _ in range(5):
        servoed_insertion(cycle, plan, 0.0, attempts=1)
        leaf.tick_once()
        assert leaf.status == Status.SUCCESS and context.servoing
    assert leaf.feedback_message.startswith("fits: first point 100%")
    assert len(json.loads((tmp_path / "servo.json").read_text())["monitor"]) == 5
    for _ in range(3):
        servoed_insertion(cycle, plan, 0.3, attempts=40)  # the servoed position is 0.3 mm off: the model no longer fits
        leaf.tick_once()
        if not context.servoing:
            break
    assert leaf.status == Status.SUCCESS and not context.servoing and context.predictor is None
    assert "servoing off, collecting 5 more" in leaf.feedback_message
    assert context.state.validation_from == 0 and context.state.required_insertions == 5
    saved = json.loads((tmp_path / "servo.json").read_text())
    assert saved["enabled"] is False and saved["history"][-1]["event"] == "drift_detected"
    assert cycle.get(keys.MONITOR_VERDICT)["drift"] is True


def test_a_provisional_model_is_judged_by_where_it_starts_the_spiral_and_withdrawn_when_it_does_not_pay(
    tmp_path: Path, cycle: py_trees.blackboard.Client
) -> None:
    leaf, context, plan = monitored(tmp_path, cycle, stage=PROVISIONAL)
    limit = provisional_limit_mm(context.recipe)
    required = context.state.required_insertions
    for _ in range(8):
        servoed_insertion(cycle, plan, limit / 2, attempts=12)  # never the first point, but well inside the limit
        leaf.tick_once()
        assert leaf.status == Status.SUCCESS and context.servoing, leaf.feedback_message
    for _ in range(context.recipe.monitor.window):
        servoed_insertion(cycle, plan, limit * 2, attempts=200)
        leaf.tick_once()
        if not context.servoing:
            break
    assert not context.servoing and context.predictor is None and "until the next training" in leaf.feedback_message
    assert context.state.validation_from is None and context.state.required_insertions == required, "not drift: no relearning"
    saved = json.loads((tmp_path / "servo.json").read_text())
    assert saved["enabled"] is False and saved["history"][-1]["event"] == "provisional_withdrawn"


def test_a_provisional_model_that_starts_the_spiral_no_nearer_than_the_approach_alone_is_withdrawn(
    tmp_path: Path, cycle: py_trees.blackboard.Client
) -> None:
    """Inside the provisional limit is not enough: the model must bring the spiral's start nearer the
    hole than where the arm came without it, over the same insertions."""
    leaf, context, plan = monitored(tmp_path, cycle, stage=PROVISIONAL)
    limit = provisional_limit_mm(context.recipe)
    for _ in range(context.recipe.monitor.window):
        servoed_insertion(cycle, plan, limit / 4, attempts=8, approach_offset_mm=limit / 2)  # halves the distance: pays
        leaf.tick_once()
        assert context.servoing, leaf.feedback_message
    assert leaf.feedback_message.startswith("pays:")
    farther = 0
    while context.servoing and farther < context.recipe.monitor.window:
        servoed_insertion(cycle, plan, limit / 2, attempts=20, approach_offset_mm=limit / 8)  # well inside the limit, yet farther
        leaf.tick_once()
        farther += 1
    assert not context.servoing and "no nearer than without servoing" in leaf.feedback_message
    assert farther < context.recipe.monitor.window, "withdrawn before the window filled with the new insertions"
    saved = json.loads((tmp_path / "servo.json").read_text())
    assert saved["history"][-1]["event"] == "provisional_withdrawn" and saved["monitor_verdict"]["drift"] is True


def test_an_insertion_servoed_by_the_model_before_a_switch_is_not_held_against_the_new_one(
    tmp_path: Path, cycle: py_trees.blackboard.Client
) -> None:
    leaf, context, plan = monitored(tmp_path, cycle)
    context.state.model = "models/new/model.pt"
    servoed_insertion(cycle, plan, 1.0, attempts=300)
    cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": "models/old/model.pt"}])
    leaf.tick_once()
    assert leaf.status == Status.SUCCESS and context.servoing and context.state.monitor == []
    assert "no longer in use" in leaf.feedback_message
    cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": "models/new/model.pt"}])
    leaf.tick_once()
    assert len(context.state.monitor) == 1


def test_monitor_that_cannot_save_fails_with_the_reason(tmp_path: Path, cycle: py_trees.blackboard.Client) -> None:
    leaf, context, plan = monitored(tmp_path, cycle)
    (tmp_path / "blocked").write_text("a file where the component's directory should be")
    context.component_dir = tmp_path / "blocked" / "led"
    servoed_insertion(cycle, plan, 0.0, attempts=1)
    leaf.tick_once()
    assert leaf.status == Status.FAILURE
    assert cycle.get(keys.FAILURE_REASON).startswith("MonitorServo: could not save the servo state")


@pytest.mark.slow
def test_a_learning_step_that_fails_after_an_insertion_leaves_it_a_success(
    tmp_path: Path, write_recipe: Callable[..., Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    import core.dataset

    monkeypatch.setattr(core.dataset.cv2, "imwrite", lambda *_args, **_kwargs: False)  # a full or failing disk
    recipe = write_recipe("led", {"collection": {"samples_per_insertion": 4, "refine_steps": 2}})
    workspace = tmp_path / "ws"
    result = CliRunner().invoke(app, [
        "run", str(recipe), "--cell", str(SIM_CELL), "--insertions", "2", "--initial-error-mm", "0.3",
        "--workspace", str(workspace), "--no-snapshots",
    ])
    assert result.exit_code == 0, result.output
    summary = json.loads(next((workspace / "led" / "runs").glob("*/summary.json")).read_text())
    records = summary["records"]
    assert [r["outcome"] for r in records] == ["inserted", "inserted"]
    assert all(r["success"] and r["failure_reason"] is None and r["collected_insertion"] is None for r in records)
    assert all(r["learning_failure"].startswith("CaptureAndLabel: OSError: could not write") for r in records)
    assert summary["aggregate"]["successes"] == 2 and summary["aggregate"]["learning_failures"] == 2
    dataset = workspace / "led" / "dataset"
    assert not (dataset / "insertions").exists() and list(dataset.glob(".pending-*")) == []
    events = [json.loads(line)["event"] for line in next((workspace / "led" / "runs").glob("*/events.jsonl")).read_text().splitlines()]
    assert events.count("cycle_finished") == 2 and "insertion_collected" not in events


def test_the_part_goes_back_into_its_hole_after_a_failed_learning_step(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    from behaviors.motion import ReinsertPart

    sim, recipe, plan, worker = inserted
    point = Pose(np.asarray(cycle.get(keys.INSERTED_AT)), plan.hover.rotation)
    worker.call(lambda b: b.move_linear(point.with_position(point.position + plan.basis[1] * 0.4 * MM), fine=True))
    leaf = ReinsertPart("ReinsertPart", plan, recipe.spiral.tolerance_mm)
    leaf.setup(worker=worker)
    assert tick(leaf, worker) == Status.SUCCESS and leaf.feedback_message == "part back in its hole (attempt 1)"
    worker.call(lambda b: b.gripper_open())
    assert sim.rejected_parts == 0 and sim.dropped_parts == 0, "released into its hole, not dropped"


def test_a_part_whose_success_point_no_longer_fits_goes_back_by_a_fine_search_around_it(
    inserted: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    """Where the spiral inserted it lies just outside the region now (a thin region, the arm's
    repeatability, a slip): one attempt there would lose a good part; the grid around it finds it."""
    from behaviors.motion import ReinsertPart

    sim, recipe, plan, worker = inserted
    centre = sim.true_centered_tcp()  # the scenario is built from the truth; the leaf sees only the blackboard
    assert centre is not None
    contact = sim._settings.contact
    beyond = recipe.insertion_tolerance_mm / 2 + contact.chamfer_mm + 0.04
    outside = centre + plan.basis[0] * beyond * MM
    cycle.set(keys.INSERTED_AT, outside)
    lifted = Pose(outside, plan.hover.rotation)
    worker.call(lambda b: b.move_linear(lifted, fine=True))
    assert not worker.call(lambda b: plan.attempt_at(b, lifted)).inserted, "one attempt at the old point does not go in"
    leaf = ReinsertPart("ReinsertPart", plan, recipe.spiral.tolerance_mm)
    leaf.setup(worker=worker)
    assert tick(leaf, worker) == Status.SUCCESS, leaf.feedback_message
    assert leaf.feedback_message.startswith("part back in its hole (attempt ") and not leaf.feedback_message.endswith("(attempt 1)")


def test_samples_are_visited_nearest_first_the_same_positions_on_a_shorter_path() -> None:
    rng = np.random.default_rng(3)
    start = np.zeros(3)
    drawn = [np.array([*rng.uniform(-1e-3, 1e-3, 2), rng.uniform(0, 1e-3)]) for _ in range(100)]
    ordered = nearest_neighbour_order(start, drawn)

    def path_length(points: list[np.ndarray]) -> float:
        return float(sum(np.linalg.norm(b - a) for a, b in zip([start, *points[:-1]], points, strict=True)))

    assert sorted(map(tuple, ordered)) == sorted(map(tuple, drawn))
    assert path_length(ordered) < path_length(drawn) / 2
    assert np.allclose(ordered[0], min(drawn, key=lambda p: float(np.linalg.norm(p - start))))


def confirmable_model(tmp_path: Path, cycle: py_trees.blackboard.Client, insertions: int, val_rmse_mm: float) -> tuple[MonitorServo, Any, Any]:
    """A provisional model trained on `insertions`, the collection going on to 15."""
    leaf, context, plan = monitored(tmp_path, cycle, stage=PROVISIONAL)
    context.state.model, context.state.model_insertions, context.state.val_rmse_mm = "models/n/model.pt", insertions, val_rmse_mm
    context.state.required_insertions = 15
    add_insertions(context, 12)
    cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": "models/n/model.pt"}])
    return leaf, context, plan


def hits_needed(clearance_mm: float, threshold_mm: float, confidence: float) -> int:
    """How many first-point hits in a row rule out, with `confidence`, an error above the threshold."""
    rate_at_threshold = 1 - math.exp(-(clearance_mm**2) / (2 * threshold_mm**2))
    return math.ceil(math.log(1 - confidence) / math.log(rate_at_threshold))


def test_a_provisional_model_inside_the_threshold_becomes_final_once_its_servoed_hits_show_it_with_confidence(
    tmp_path: Path, cycle: py_trees.blackboard.Client
) -> None:
    leaf, context, plan = confirmable_model(tmp_path, cycle, insertions=10, val_rmse_mm=0.03)
    recipe = context.recipe
    needed = hits_needed(recipe.insertion_tolerance_mm / 2, recipe.training.rmse_threshold_mm, 0.95)
    assert needed > recipe.monitor.window, "more than the drift window holds: every servoed insertion of the model counts"
    for hit in range(needed):
        assert context.state.stage == PROVISIONAL and context.needs_data, f"final after {hit} hits"
        servoed_insertion(cycle, plan, 0.0, attempts=1)
        cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": "models/n/model.pt"}])
        leaf.tick_once()
        assert leaf.status == Status.SUCCESS and context.servoing
    assert context.final and not context.needs_data, "final: the collection stops"
    saved = json.loads((tmp_path / "servo.json").read_text())
    confirmed = saved["history"][-1]
    assert confirmed["event"] == "servo_confirmed" and confirmed["first_points"] == confirmed["servoed_insertions"] == needed
    assert confirmed["servoed_upper_mm"] <= recipe.training.rmse_threshold_mm and f"{needed} of {needed}" in confirmed["why"]
    assert leaf.feedback_message.startswith("final:")


@pytest.mark.parametrize(("insertions", "val_rmse_mm", "why"), [(3, 0.03, "an early model"), (10, 0.06, "outside the threshold")])
def test_servoed_hits_never_make_an_early_model_or_one_outside_the_threshold_final(
    tmp_path: Path, cycle: py_trees.blackboard.Client, insertions: int, val_rmse_mm: float, why: str
) -> None:
    leaf, context, plan = confirmable_model(tmp_path, cycle, insertions, val_rmse_mm)
    for _ in range(3 * hits_needed(context.recipe.insertion_tolerance_mm / 2, context.recipe.training.rmse_threshold_mm, 0.95)):
        servoed_insertion(cycle, plan, 0.0, attempts=1)
        cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": "models/n/model.pt"}])
        leaf.tick_once()
    assert context.servoing and context.state.stage == PROVISIONAL, why
    assert all(entry["event"] != "servo_confirmed" for entry in context.state.history)


def test_the_prior_is_withdrawn_at_its_first_servoed_insertion_that_did_harm(tmp_path: Path, cycle: py_trees.blackboard.Client) -> None:
    """The prior's error on a new component is only estimated from other components: one insertion that
    servoing left farther from the hole than the limit and than the arm's approach alone withdraws it."""
    leaf, context, plan = monitored(tmp_path, cycle, stage=PROVISIONAL)
    prior_model = "models/prior-v1/model.pt"
    context.state.model, context.state.prior = prior_model, {"version": 1, "model": prior_model, "estimate_mm": 0.3}
    limit = provisional_limit_mm(context.recipe)
    for offset, approach in ((limit * 2, limit * 3), (limit / 2, limit / 4)):  # far but nearer than the approach; near
        servoed_insertion(cycle, plan, offset, attempts=30, approach_offset_mm=approach)
        cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": prior_model}])
        leaf.tick_once()
        assert context.servoing, leaf.feedback_message
    servoed_insertion(cycle, plan, limit * 1.5, attempts=90, approach_offset_mm=limit)
    cycle.set(keys.SERVO_ITERATIONS, [{"iteration": 1, "model": prior_model}])
    leaf.tick_once()
    assert not context.servoing and "the prior left the part" in leaf.feedback_message
    saved = json.loads((tmp_path / "servo.json").read_text())
    assert saved["history"][-1]["event"] == "provisional_withdrawn" and saved["model"] == prior_model


def test_a_model_of_its_own_gets_the_provisional_models_patience_where_the_prior_would_be_withdrawn(
        tmp_path: Path, cycle: py_trees.blackboard.Client) -> None:
    leaf, context, plan = monitored(tmp_path, cycle, stage=PROVISIONAL)
    limit = provisional_limit_mm(context.recipe)
    servoed_insertion(cycle, plan, limit * 1.5, attempts=90, approach_offset_mm=limit)
    leaf.tick_once()
    assert context.servoing and leaf.feedback_message.startswith("watching")
