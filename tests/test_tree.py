"""Leaves and the cycle tree ticked against the real sim backend."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.gates import ServoEnabled
from behaviors.motion import MoveTo, fixed
from behaviors.tree import build_cycle_tree
from core.backend_worker import BackendWorker
from core.geometry import MM
from sim.backend import SimBackend
from tests.learning_helpers import FixedModel, make_context
from tests.sim_helpers import sim_backend


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


class GatedSim:
    """The real sim, but move_linear waits for a gate: stands in for a slow real arm."""

    def __init__(self, sim: SimBackend) -> None:
        self.sim = sim
        self.gate = threading.Event()
        self.stopped = threading.Event()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sim, name)

    def move_linear(self, target: Any, fine: bool = False, blend_m: float = 0.0) -> None:
        if not self.gate.wait(10.0):
            raise TimeoutError("gate never opened")
        self.sim.move_linear(target, fine, blend_m)

    def stop(self) -> None:
        self.stopped.set()
        self.gate.set()


def tick_until_done(tree: py_trees.trees.BehaviourTree, worker: BackendWorker, max_ticks: int = 20000) -> Status:
    for _ in range(max_ticks):
        tree.tick()
        if tree.root.status != Status.RUNNING:
            return tree.root.status
        worker.wait_for_activity(0.05)
    raise AssertionError("tree did not finish")


def test_move_leaf_returns_running_without_blocking_and_stops_on_preemption() -> None:
    sim, _, plan = sim_backend("led")
    gated = GatedSim(sim)
    worker = BackendWorker(gated)  # type: ignore[arg-type]
    worker.start()
    try:
        leaf = MoveTo("MoveToFeeder", fixed(plan.feeder_approach))
        leaf.setup(worker=worker)
        leaf.tick_once()
        assert leaf.status == Status.RUNNING
        leaf.tick_once()
        assert leaf.status == Status.RUNNING  # still waiting for the arm, and the tick returned
        leaf.stop(Status.INVALID)  # preempted by a higher-priority branch
        assert gated.stopped.wait(2.0), "terminate() must stop the motion it started"
        gated.gate.clear()
        gated.stopped.clear()
        leaf.tick_once()
        assert leaf.status == Status.RUNNING
        gated.gate.set()
        deadline = time.monotonic() + 5.0  # the preempted move may finish first and wake the worker's waiters
        while leaf.status == Status.RUNNING and time.monotonic() < deadline:
            worker.wait_for_activity(0.5)
            leaf.tick_once()
        assert leaf.status == Status.SUCCESS
        assert np.allclose(sim.true_tcp_pose().position, plan.feeder_approach.position, atol=6 * sim._settings.arm.reached_std_m)
    finally:
        gated.gate.set()
        worker.shutdown()


def test_a_timed_leaf_alone_notes_its_span_where_no_cycle_set_the_keys(write_cell: Callable[..., Path]) -> None:
    # the clock charged with motion alone: the controller's own time between jobs (what building and ticking the
    # tree took here, more under load) would move the span's start off the reading before it
    sim, _, plan = sim_backend("led", write_cell({"backend": {"time_model": {"charge_compute_time": False}}}))
    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda b: b.connect())
        leaf = MoveTo("MoveToFeeder", fixed(plan.feeder_approach), phase="return")
        tree = py_trees.trees.BehaviourTree(leaf)
        tree.setup(worker=worker)
        started_s = sim.now()
        assert tick_until_done(tree, worker) == Status.SUCCESS
        reader = py_trees.blackboard.Client(name="reader")
        reader.register_key(keys.PHASES, access=Access.READ)
        [span] = reader.get(keys.PHASES)
        assert span["phase"] == "return" and span["leaf"] == "MoveToFeeder"
        assert span["start_s"] == pytest.approx(started_s, abs=1e-3) and span["start_s"] + span["duration_s"] == pytest.approx(sim.now(), abs=1e-3)
    finally:
        worker.shutdown()


def test_servo_gate_is_off_until_the_component_has_a_validated_model(tmp_path: Path) -> None:
    _, recipe, plan = sim_backend("led")
    gate = ServoEnabled("ServoEnabled")
    gate.setup()
    gate.tick_once()
    assert gate.status == Status.FAILURE and "learning off" in gate.feedback_message
    context = make_context(tmp_path, recipe, plan)
    gate.setup(servo=context)
    gate.tick_once()
    assert gate.status == Status.FAILURE and "no validated model" in gate.feedback_message
    context.state.enabled = True
    gate.tick_once()
    assert gate.status == Status.FAILURE, "enabled in the state but no model loaded: not servoing"
    context.predictor = FixedModel(0.0)
    gate.tick_once()
    assert gate.status == Status.SUCCESS and context.servoing


def run_cycle(sim: SimBackend, recipe: Any, plan: Any, offset_mm: tuple[float, float] = (0.0, 0.0)) -> tuple[Status, dict[str, Any], py_trees.trees.BehaviourTree]:
    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda b: b.connect())
        tree = py_trees.trees.BehaviourTree(build_cycle_tree(recipe, plan, 30 * MM, learning=False))
        tree.setup(worker=worker)
        client = py_trees.blackboard.Client(name="test")
        for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
            client.register_key(key, access=Access.WRITE)
            client.set(key, default)
        client.set(keys.APPROACH_OFFSET, np.array(offset_mm) * MM)
        status = tick_until_done(tree, worker)
        values = {key: client.get(key) for key in keys.CYCLE_KEYS_WITH_DEFAULTS}
        return status, values, tree
    finally:
        worker.shutdown()


def find(tree: py_trees.trees.BehaviourTree, name: str) -> py_trees.behaviour.Behaviour:
    return next(node for node in tree.root.iterate() if node.name == name)


def test_cycle_inserts_and_releases(write_cell: Callable[..., Path]) -> None:
    sim, recipe, plan = sim_backend("c1", write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}))
    status, values, tree = run_cycle(sim, recipe, plan, (0.4, 0.0))
    assert status == Status.SUCCESS
    assert values[keys.ATTEMPTS] > 1
    assert values[keys.GRASP_ATTEMPTS] == 1
    assert find(tree, "RejectPart").status == Status.INVALID
    assert sim.rejected_parts == 0 and sim.dropped_parts == 0
    # retracted along the insertion direction to the safe height above the hole (the retract blends
    # into whatever move comes next: here none, so it ends where it was going)
    sim.wait_for_motion()
    assert sim.true_tcp_pose().position[2] == pytest.approx(plan.above_hole.position[2], abs=6 * sim._settings.arm.reached_std_m)


def test_a_cycle_records_its_time_split_phase_by_phase_on_the_cell_clock(write_cell: Callable[..., Path]) -> None:
    sim, recipe, plan = sim_backend("c1", write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}))
    started_s = sim.now()
    status, values, _ = run_cycle(sim, recipe, plan, (0.4, 0.0))
    ended_s = sim.now()
    assert status == Status.SUCCESS
    phases = values[keys.PHASES]
    assert [(p["phase"], p["leaf"]) for p in phases] == [
        ("grasp", "OpenGripper"), ("return", "MoveToFeeder"), ("grasp", "DescendToPart"), ("grasp", "CloseGripper"),
        ("lift", "LiftFromFeeder"), ("transit", "MoveAboveHole"), ("approach", "MoveAboveHole"),
        ("insert", "SpiralSearch"), ("release", "ReleasePart"), ("retract", "Retract"),
    ]
    assert all(p["duration_s"] > 0 for p in phases)
    ends = [p["start_s"] + p["duration_s"] for p in phases]
    assert all(end <= following["start_s"] + 1e-4 for end, following in zip(ends, phases[1:], strict=False)), "spans overlap"
    assert started_s <= phases[0]["start_s"] and ends[-1] <= ended_s + 1e-4
    # the spans are the cycle: only the controller's ticks between leaves are left out
    assert sum(p["duration_s"] for p in phases) > 0.97 * (ended_s - started_s)
    insert = phases[7]
    assert insert["start_s"] == pytest.approx(values[keys.SEARCH_STARTED_S], abs=1e-3)
    assert insert["start_s"] + insert["duration_s"] == pytest.approx(values[keys.INSERTED_S], abs=1e-3)
    assert values[keys.ATTEMPTS] > 1, "the search's attempts are one span, not one each"


def test_grasp_failure_retries_a_bounded_number_of_times(write_cell: Callable[..., Path]) -> None:
    sim, recipe, plan = sim_backend("led", write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 1.0}}}))
    status, values, tree = run_cycle(sim, recipe, plan)
    assert status == Status.FAILURE
    assert values[keys.GRASP_ATTEMPTS] == recipe.grasp.max_retries + 1
    assert "grasp failed" in values[keys.FAILURE_REASON]
    assert find(tree, "Insert").status == Status.INVALID  # never went to the board empty-handed
    assert values[keys.SEARCH_START] is None


def test_exhausted_spiral_rejects_the_part(write_cell: Callable[..., Path]) -> None:
    sim, recipe, plan = sim_backend("led", write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}))
    narrow = recipe.model_copy(update={"spiral": recipe.spiral.model_copy(update={"search_radius_mm": 0.2})})
    status, values, tree = run_cycle(sim, narrow, plan, (1.5, 0.0))
    assert status == Status.FAILURE
    assert "spiral search exhausted" in values[keys.FAILURE_REASON]
    assert values[keys.ATTEMPTS] == find(tree, "SpiralSearch").pattern_size  # type: ignore[attr-defined]
    assert find(tree, "ReportRejected").status == Status.FAILURE
    assert find(tree, "ReleaseAndRetract").status == Status.INVALID
    assert sim.rejected_parts == 1
    assert np.allclose(sim.true_tcp_pose().position, plan.reject.position, atol=6 * sim._settings.arm.reached_std_m)


def run_servoed_search(sim: SimBackend, recipe: Any, plan: Any, aimed_off_mm: float, fallback: bool,
                       budget_mm: float | None = 0.2, context: Any = None) -> tuple[Status, dict[str, Any], Any]:
    """SpiralSearch alone, the part held above its hole, as servoing would hand over: the aim
    `aimed_off_mm` off the hover pose, a 0.2 mm budget and, with `fallback`, the approach (the hover
    pose); set up with `context`'s servoing where one is given."""
    from behaviors.spiral_search import SpiralSearch

    worker = BackendWorker(sim)
    worker.start()
    try:
        worker.call(lambda b: (b.connect(), b.move_linear(plan.feeder_pick), b.gripper_close(), b.move_linear(plan.hover)))
        leaf = SpiralSearch("SpiralSearch", plan, recipe.spiral)
        client = py_trees.blackboard.Client(name="servo")
        for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
            client.register_key(key, access=Access.WRITE)
            client.set(key, default)
        client.set(keys.SEARCH_START, plan.hover.with_position(plan.hover.position + aimed_off_mm * MM * plan.basis[0]))
        client.set(keys.SEARCH_BUDGET, None if budget_mm is None else budget_mm * MM)
        client.set(keys.SEARCH_FINE_RADIUS, None if budget_mm is None else 0.05 * MM)
        client.set(keys.SEARCH_FALLBACK_START, plan.hover if fallback else None)
        tree = py_trees.trees.BehaviourTree(leaf)
        tree.setup(worker=worker, **({} if context is None else {"servo": context}))
        status = tick_until_done(tree, worker)
        return status, {key: client.get(key) for key in keys.CYCLE_KEYS_WITH_DEFAULTS}, leaf
    finally:
        worker.shutdown()


def test_a_servoed_search_that_finds_nothing_rejects_unless_servoing_went_beyond_the_labels_reach(write_cell: Callable[..., Path]) -> None:
    from core.spiral import servoed_offsets

    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}})
    sim, recipe, plan = sim_backend("led", cell)
    within_budget = len(servoed_offsets(recipe.spiral.tolerance_mm * MM, 0.05 * MM, 0.2 * MM))
    status, values, _ = run_servoed_search(sim, recipe, plan, aimed_off_mm=1.2, fallback=False)
    assert status == Status.FAILURE and "servoed budget" in values[keys.FAILURE_REASON]
    assert values[keys.ATTEMPTS] == within_budget

    sim, recipe, plan = sim_backend("led", cell)
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=1.2, fallback=True)
    assert status == Status.SUCCESS, values[keys.FAILURE_REASON]
    assert within_budget < values[keys.ATTEMPTS] < within_budget + leaf.pattern_size
    assert float(np.linalg.norm(values[keys.INSERTED_AT] - plan.hover.position)) < 0.5 * MM, "found from the approach"


class SeesOneError:
    """A model whose every look says the hole is `error_mm` (in-plane, the plan's basis) from the TCP."""

    def __init__(self, context: Any, plan: Any, error_mm: tuple[float, float]) -> None:
        from core.servo_geometry import normalize

        error = (error_mm[0] * plan.basis[0] + error_mm[1] * plan.basis[1]) * MM
        self.y = np.array([float(normalize(float(np.dot(crop.error_direction, error)), crop.focal_px, crop.size_px, crop.depth_m))
                           for crop in context.crops.values()])
        self.path = Path("sees-one-error")
        self.metadata: dict[str, Any] = {}

    def predict(self, crops: list[np.ndarray]) -> np.ndarray:
        return self.y.copy()


@pytest.mark.slow  # 5 s: two whole spirals
def test_a_fruitless_search_beyond_the_labels_reach_looks_at_its_aim_before_the_whole_spiral(
        write_cell: Callable[..., Path], tmp_path: Path) -> None:
    """The aim 1.2 mm off the approach, the hole at the approach. A look from half the labels' reach
    off the aim (towards the approach) that puts the hole back at the aim makes the aim stand: the
    part is rejected without the whole spiral. A look that puts it elsewhere runs the whole spiral,
    which finds the hole."""
    from core.spiral import servoed_offsets

    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}})
    sim, recipe, plan = sim_backend("led", cell)
    look_mm = 0.5 * recipe.collection.max_inplane_offset_mm
    back_to_aim = make_context(tmp_path / "a", recipe, plan)
    back_to_aim.predictor = SeesOneError(back_to_aim, plan, (look_mm, 0.0))  # the look is look_mm towards -basis[0]
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=1.2, fallback=True, context=back_to_aim)
    assert status == Status.FAILURE
    assert "inside the budget" in values[keys.FAILURE_REASON]
    check = values[keys.SEARCH_AIM_CHECK]
    assert check["aim_stands"] and check["look_from_aim_mm"] == pytest.approx(look_mm)
    assert check["estimate_from_aim_mm"] < 0.05
    tolerance = recipe.spiral.tolerance_mm * MM
    budget_and_aliases = len(servoed_offsets(tolerance, 0.05 * MM, 0.2 * MM)) + len(servoed_offsets(tolerance, 0.0, 0.2 * MM))
    assert values[keys.ATTEMPTS] == budget_and_aliases, "the budget and the one pin-to-pin shift within reach, no whole spiral"

    sim, recipe, plan = sim_backend("led", cell)
    elsewhere = make_context(tmp_path / "b", recipe, plan)
    elsewhere.predictor = SeesOneError(elsewhere, plan, (0.0, 0.0))  # the hole where the look is: 0.5 mm off the aim
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=1.2, fallback=True, context=elsewhere)
    assert status == Status.SUCCESS, values[keys.FAILURE_REASON]
    assert not values[keys.SEARCH_AIM_CHECK]["aim_stands"]
    assert values[keys.SEARCH_AIM_CHECK]["estimate_from_aim_mm"] == pytest.approx(look_mm, abs=0.02)
    assert budget_and_aliases < values[keys.ATTEMPTS] < budget_and_aliases + leaf.pattern_size
    assert float(np.linalg.norm(values[keys.INSERTED_AT] - plan.hover.position)) < 0.5 * MM, "found from the approach"


def test_a_whole_spiral_from_an_aim_off_the_approach_that_finds_nothing_searches_the_approach(write_cell: Callable[..., Path]) -> None:
    """Servoing carried the aim 2 mm off the approach (the hole is at the approach): the whole spiral
    around the aim cannot reach it; the search's guarantee holds from the approach, which it then searches."""
    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}})
    sim, recipe, plan = sim_backend("led", cell)
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=2.0, fallback=False, budget_mm=None)
    assert status == Status.FAILURE and values[keys.ATTEMPTS] == leaf.pattern_size
    assert "cannot go in within" in values[keys.FAILURE_REASON], "a rejected part's record says why"
    sim, recipe, plan = sim_backend("led", cell)
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=2.0, fallback=True, budget_mm=None)
    assert status == Status.SUCCESS, values[keys.FAILURE_REASON]
    assert leaf.pattern_size < values[keys.ATTEMPTS] < 2 * leaf.pattern_size
    assert float(np.linalg.norm(values[keys.INSERTED_AT] - plan.hover.position)) < 0.5 * MM, "found from the approach"


def test_a_pin_header_servoed_one_pitch_off_is_found_at_the_pin_to_pin_shift_before_the_whole_spiral(
        write_cell: Callable[..., Path]) -> None:
    from core.spiral import pin_alias_shifts, servoed_offsets

    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}})
    sim, recipe, plan = sim_backend("ph", cell)
    pitch = pin_alias_shifts(np.asarray(plan.pin_offsets), radius=1.0)[0]
    assert float(np.linalg.norm(pitch)) == pytest.approx(2.54 * MM)
    assert abs(float(pitch[0])) == pytest.approx(2.54 * MM), "the header's row runs along basis[0]"
    tolerance = recipe.spiral.tolerance_mm * MM
    within_budget, coarse = len(servoed_offsets(tolerance, 0.05 * MM, 0.2 * MM)), len(servoed_offsets(tolerance, 0.0, 0.2 * MM))
    status, values, leaf = run_servoed_search(sim, recipe, plan, aimed_off_mm=2.54, fallback=True)
    assert status == Status.SUCCESS, values[keys.FAILURE_REASON]
    assert within_budget < values[keys.ATTEMPTS] <= within_budget + coarse, "at the first shift: the one back into reach"
    assert values[keys.ATTEMPTS] < leaf.pattern_size / 10
    assert float(np.linalg.norm(values[keys.INSERTED_AT] - plan.hover.position)) < 0.5 * MM, "each pin in its own hole"
