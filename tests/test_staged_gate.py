"""Servoing in stages: a provisional model as soon as it pays, the final one once it passes the
threshold; a model no better than spiral search is never used, and a worse retrain never replaces
a better model."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import py_trees
import pytest

from behaviors.training_gate import TrainingGate
from core.servo_state import FINAL, PROVISIONAL, provisional_limit_mm
from core.training import TrainingOutcome
from tests.learning_helpers import FixedModel, ScriptedSupervisor, add_insertions, add_labelled_insertions, make_context
from tests.sim_helpers import sim_backend


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


class Models:
    """Loads a stand-in model per checkpoint, so a test can tell which model is in use."""

    def __init__(self) -> None:
        self.loaded: list[Path] = []

    def __call__(self, checkpoint: Path, recipe: Any) -> FixedModel:
        self.loaded.append(checkpoint)
        model = FixedModel(0.0)
        model.path = checkpoint
        return model


def gate_for(tmp_path: Path, **training: Any) -> tuple[TrainingGate, Any, ScriptedSupervisor, Models]:
    _, recipe, plan = sim_backend("led")
    if training:
        recipe = recipe.model_copy(update={"training": recipe.training.model_copy(update=training)})
    models = Models()
    context = make_context(tmp_path, recipe, plan, load_model=models)
    gate = TrainingGate("TrainingGate")
    gate.setup(servo=context)
    return gate, context, context.trainer, models  # type: ignore[return-value]


def train_to(gate: TrainingGate, context: Any, supervisor: ScriptedSupervisor, insertions: int, rmse_mm: float, tmp_path: Path) -> None:
    add_insertions(context, insertions)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started[-1] == insertions, gate.feedback_message
    supervisor.outcome = TrainingOutcome(True, tmp_path / f"models/n{insertions}", {"val_rmse_mm": rmse_mm}, "")
    gate.tick_once()


def test_the_limit_is_four_spiral_pitches_inside_half_the_search_radius() -> None:
    _, recipe, _ = sim_backend("led")
    assert (recipe.spiral.tolerance_mm, recipe.spiral.search_radius_mm) == (0.1, 1.5)
    assert provisional_limit_mm(recipe) == pytest.approx(0.4), "four pitches of 0.1 mm, inside 0.75 mm"
    narrow = recipe.model_copy(update={"spiral": recipe.spiral.model_copy(update={"search_radius_mm": 0.6})})
    assert provisional_limit_mm(narrow) == pytest.approx(0.3), "half the search radius where that is less"
    given = recipe.model_copy(update={"training": recipe.training.model_copy(update={"provisional_rmse_mm": 0.2})})
    assert provisional_limit_mm(given) == pytest.approx(0.2), "the recipe's own limit"
    assert provisional_limit_mm(recipe) > recipe.training.rmse_threshold_mm


def test_provisional_then_final(tmp_path: Path) -> None:
    gate, context, supervisor, models = gate_for(tmp_path)
    limit, threshold = provisional_limit_mm(context.recipe), context.recipe.training.rmse_threshold_mm
    more = context.recipe.collection.more_insertions
    train_to(gate, context, supervisor, 10, (limit + threshold) / 2, tmp_path)
    assert context.servoing and context.state.stage == PROVISIONAL and not context.final
    assert context.predictor.path == tmp_path / "models/n10/model.pt"
    assert context.needs_data and context.required == 10 + more, "keeps collecting while provisional"
    assert context.status()["stage"] == PROVISIONAL
    assert "servoing provisionally" in gate.feedback_message
    train_to(gate, context, supervisor, 10 + more, threshold / 2, tmp_path)
    assert context.final and context.state.stage == FINAL and context.predictor.path == tmp_path / f"models/n{10 + more}/model.pt"
    assert [e["event"] for e in context.state.history] == ["servo_provisional", "servo_enabled"]
    assert supervisor.configs[-1].training.ensemble_members == 1, "the final model servoes as soon as one network passes"
    supervisor.outcome = TrainingOutcome(False, tmp_path / "models/extension", None, "stopped")
    gate.tick_once()  # the extension started on the tick after the switch now ends, and is not tried again
    add_insertions(context, 30)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [10, 10 + more, 10 + more], "a final model is extended once and never retrained"
    assert context.final and context.state.history[-1]["event"] == "extension_failed"


def test_a_model_no_better_than_spiral_search_is_never_switched_on(tmp_path: Path) -> None:
    gate, context, supervisor, models = gate_for(tmp_path)
    train_to(gate, context, supervisor, 10, provisional_limit_mm(context.recipe) * 1.01, tmp_path)
    assert not context.servoing and context.state.stage is None and models.loaded == []
    assert context.state.history[-1]["event"] == "more_data_requested"


def test_a_regressing_retrain_does_not_replace_the_better_model(tmp_path: Path) -> None:
    gate, context, supervisor, models = gate_for(tmp_path)
    limit, threshold = provisional_limit_mm(context.recipe), context.recipe.training.rmse_threshold_mm
    more = context.recipe.collection.more_insertions
    good = threshold + (limit - threshold) / 4
    train_to(gate, context, supervisor, 10, good, tmp_path)
    in_use = context.predictor.path
    train_to(gate, context, supervisor, 10 + more, good * 1.5, tmp_path)
    assert context.servoing and context.predictor.path == in_use and context.state.val_rmse_mm == good
    assert context.state.history[-1]["event"] == "model_kept" and context.required == 10 + 2 * more
    assert models.loaded == [in_use], "the worse model was never loaded"


@pytest.mark.parametrize("continue_epochs", [None, 15])
def test_a_first_model_after_the_early_insertions_servos_provisionally_only(tmp_path: Path, continue_epochs: int | None) -> None:
    gate, context, supervisor, _ = gate_for(tmp_path, continue_epochs=continue_epochs)
    early, full = context.recipe.training.provisional_insertions, context.recipe.collection.insertions
    assert early is not None and early < full
    add_insertions(context, early - 1)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [] and f"a first model at {early}" in gate.feedback_message
    threshold = context.recipe.training.rmse_threshold_mm
    train_to(gate, context, supervisor, early, threshold / 2, tmp_path)
    assert supervisor.configs[-1].training.validation_insertions == 1, "one of the early insertions is held out"
    assert context.servoing and context.state.stage == PROVISIONAL and not context.final, "early: never final, however good"
    assert context.needs_data and context.required == full
    assert supervisor.configs[-1].init_from is None and supervisor.configs[-1].training.max_epochs == context.recipe.training.max_epochs
    early_model = tmp_path / context.state.model
    train_to(gate, context, supervisor, full, threshold / 2, tmp_path)
    final_config = supervisor.configs[-1]
    assert final_config.training.validation_insertions == context.recipe.training.validation_insertions
    if continue_epochs is None:
        assert final_config.init_from is None and final_config.training.max_epochs == context.recipe.training.max_epochs, "from scratch"
    else:
        assert final_config.init_from == str(early_model), "the full training continues the early model in use"
        assert final_config.training.max_epochs == continue_epochs
    assert context.final and supervisor.started == [early, full]


def test_an_early_model_outside_the_limit_waits_for_the_full_collection(tmp_path: Path) -> None:
    gate, context, supervisor, models = gate_for(tmp_path)
    early, full = context.recipe.training.provisional_insertions, context.recipe.collection.insertions
    assert early is not None
    train_to(gate, context, supervisor, early, provisional_limit_mm(context.recipe) * 2, tmp_path)
    assert not context.servoing and models.loaded == [] and context.required == full
    add_insertions(context, full - 1)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [early], "no retraining before the full collection"
    add_insertions(context, full)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [early, full]
    assert supervisor.configs[-1].init_from is None, "an early model that was never used is not continued"


def test_no_early_training_when_switched_off(tmp_path: Path) -> None:
    gate, context, supervisor, _ = gate_for(tmp_path)
    context.recipe = context.recipe.model_copy(update={"training": context.recipe.training.model_copy(update={"provisional_insertions": None})})
    add_insertions(context, context.recipe.collection.insertions - 1)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == []


def test_a_model_on_the_full_collection_replaces_an_early_one_whatever_its_single_insertion_said(tmp_path: Path) -> None:
    gate, context, supervisor, _ = gate_for(tmp_path)
    early, full = context.recipe.training.provisional_insertions, context.recipe.collection.insertions
    limit, threshold = provisional_limit_mm(context.recipe), context.recipe.training.rmse_threshold_mm
    assert early is not None
    train_to(gate, context, supervisor, early, threshold / 4, tmp_path)
    assert context.state.model_insertions == early
    train_to(gate, context, supervisor, full, (limit + threshold) / 2, tmp_path)
    assert context.servoing and context.state.stage == PROVISIONAL
    assert context.predictor.path == tmp_path / f"models/n{full}/model.pt" and context.state.model_insertions == full
    assert context.state.history[-1]["event"] == "servo_provisional"


def test_cell_status_names_the_stage_and_a_withdrawn_provisional_model(tmp_path: Path) -> None:
    from cell.running.status import component_status

    gate, context, supervisor, _ = gate_for(tmp_path)
    limit, threshold = provisional_limit_mm(context.recipe), context.recipe.training.rmse_threshold_mm
    train_to(gate, context, supervisor, context.recipe.collection.insertions, (limit + threshold) / 2, tmp_path)
    assert component_status(tmp_path).servoing == "on (provisional: collecting, retraining)"
    context.withdraw_provisional({"drift": True, "reason": "mean offset above the provisional limit"})
    assert not context.servoing
    assert component_status(tmp_path).servoing == "off: provisional model withdrawn, until the next training"


def extend(gate: TrainingGate, context: Any, supervisor: ScriptedSupervisor, tmp_path: Path, rmse_mm: float, networks: int = 2) -> None:
    supervisor.outcome = TrainingOutcome(True, tmp_path / "models/extended", {"val_rmse_mm": rmse_mm, "ensemble_members": networks}, "")
    gate.tick_once()


def final_with_one_network(tmp_path: Path) -> tuple[TrainingGate, Any, ScriptedSupervisor, Models, float]:
    gate, context, supervisor, models = gate_for(tmp_path, provisional_insertions=None)
    rmse = context.recipe.training.rmse_threshold_mm / 2
    train_to(gate, context, supervisor, 10, rmse, tmp_path)
    assert context.final and context.state.model_networks == 1
    gate.tick_once()
    return gate, context, supervisor, models, rmse


def test_a_final_model_of_one_network_is_extended_to_the_recipes_ensemble_and_replaced_when_no_worse(tmp_path: Path) -> None:
    gate, context, supervisor, models, rmse = final_with_one_network(tmp_path)
    single = context.predictor.path
    config = supervisor.configs[-1]
    assert config.extend_from == str(tmp_path / "models/n10/model.pt") and config.training.ensemble_members == 2
    assert "ensemble's other networks" in gate.feedback_message and context.servoing and not context.configured
    extend(gate, context, supervisor, tmp_path, rmse * 0.9)
    assert context.predictor.path == tmp_path / "models/extended/model.pt" != single
    assert context.state.model_networks == 2 and context.state.val_rmse_mm == pytest.approx(rmse * 0.9)
    assert context.configured and context.state.history[-1]["event"] == "model_extended"
    gate.tick_once()
    gate.tick_once()
    assert len(supervisor.started) == 2, "an ensemble of the recipe's size is not extended again"


def test_an_extension_worse_than_the_network_in_use_leaves_it_and_is_not_tried_again(tmp_path: Path) -> None:
    gate, context, supervisor, models, rmse = final_with_one_network(tmp_path)
    single = context.predictor.path
    extend(gate, context, supervisor, tmp_path, rmse * 1.2)
    assert context.predictor.path == single and context.state.model_networks == 1 and context.state.val_rmse_mm == rmse
    assert models.loaded == [single], "the worse ensemble was never loaded"
    assert context.state.history[-1]["event"] == "extension_kept" and context.configured
    gate.tick_once()
    gate.tick_once()
    assert len(supervisor.started) == 2 and context.final


def test_an_extension_that_ends_after_drift_switched_servoing_off_is_dropped(tmp_path: Path) -> None:
    gate, context, supervisor, models, rmse = final_with_one_network(tmp_path)
    context.disable_for_drift({"reason": "test"})
    extend(gate, context, supervisor, tmp_path, rmse * 0.5)
    assert not context.servoing and context.state.history[-1]["event"] == "extension_dropped"
    assert models.loaded == [tmp_path / "models/n10/model.pt"], "the extension was never loaded"


def held_out_views(biases_mm: list[float], scatter_mm: float) -> list[dict[str, Any]]:
    """A training's held-out figures as `models.train` writes them: two camera views per insertion."""
    return [{"insertion": 6 + i // 2, "camera": ("cam_left", "cam_right")[i % 2], "crops": 100, "mean_mm": bias,
             "mse_mm2": bias**2 + scatter_mm**2} for i, bias in enumerate(biases_mm)]


def train_with_views(gate: TrainingGate, context: Any, supervisor: ScriptedSupervisor, insertions: int,
                     views: list[dict[str, Any]], tmp_path: Path) -> None:
    add_insertions(context, insertions)
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started[-1] == insertions, gate.feedback_message
    mse = sum(view["mse_mm2"] for view in views) / len(views)
    supervisor.outcome = TrainingOutcome(True, tmp_path / f"models/n{insertions}", {"val_rmse_mm": mse**0.5, "val_clusters": views}, "")
    gate.tick_once()


def test_a_model_inside_the_threshold_by_its_figure_but_not_with_confidence_servoes_provisionally_and_says_why(tmp_path: Path) -> None:
    """Two held-out insertions whose errors are each one view's bias: 0.035 mm by the figure, inside
    the LED's 0.05 mm, but four biases bound it only to about 0.07 mm."""
    gate, context, supervisor, _ = gate_for(tmp_path)
    train_with_views(gate, context, supervisor, 10, held_out_views([0.035, -0.035, 0.035, -0.035], 0.0), tmp_path)
    assert context.servoing and context.state.stage == PROVISIONAL and context.needs_data
    entry = context.state.history[-1]
    assert entry["event"] == "servo_provisional" and entry["val_rmse_mm"] <= context.recipe.training.rmse_threshold_mm
    assert entry["estimate"]["upper_mm"] > context.recipe.training.rmse_threshold_mm
    assert "not with 95% confidence" in entry["why"]
    assert "not with 95% confidence; 0 of 0 servoed at the first point" in gate.feedback_message


def test_the_same_figure_from_views_that_agree_is_final_and_the_decision_records_its_bound(tmp_path: Path) -> None:
    gate, context, supervisor, _ = gate_for(tmp_path)
    train_with_views(gate, context, supervisor, 10, held_out_views([0.004, -0.003, 0.002, -0.004], 0.035), tmp_path)
    assert context.final
    entry = context.state.history[-1]
    assert entry["event"] == "servo_enabled" and entry["estimate"]["upper_mm"] <= context.recipe.training.rmse_threshold_mm
    assert entry["why"].startswith("held-out RMSE 0.035") and "95% upper bound" in entry["why"]


def test_without_a_confidence_the_gate_judges_the_figure_alone(tmp_path: Path) -> None:
    gate, context, supervisor, _ = gate_for(tmp_path, final_confidence=None)
    train_with_views(gate, context, supervisor, 10, held_out_views([0.035, -0.035, 0.035, -0.035], 0.0), tmp_path)
    assert context.final and "estimate" not in context.state.history[-1]


def provisional_then_collected(tmp_path: Path, later_biases_mm: list[tuple[float, float]]) -> tuple[TrainingGate, Any, ScriptedSupervisor]:
    """A model on 10 insertions, inside the LED's 0.05 mm by its figure (0.035) but not with
    confidence, servoing provisionally; then the 5 more insertions the gate asked for, labelled."""
    gate, context, supervisor, _ = gate_for(tmp_path)
    add_labelled_insertions(context, [(0.0, 0.0)] * 10, scatter_mm=0.0, samples=1)
    views = held_out_views([0.035, -0.035, 0.035, -0.035], 0.0)
    train_with_views(gate, context, supervisor, 10, views, tmp_path)
    assert context.servoing and context.state.stage == PROVISIONAL and context.state.required_insertions == 15
    model_dir = tmp_path / "models/n10"
    model_dir.mkdir(parents=True)
    (model_dir / "metrics.json").write_text(json.dumps({"train_insertions": [0, 1, 2, 3, 4, 5, 8, 9], "validation_insertions": [6, 7],
                                                        "val_clusters": views}))
    assert add_labelled_insertions(context, later_biases_mm, scatter_mm=0.005) == [10, 11, 12, 13, 14]
    return gate, context, supervisor


def tick_until(gate: TrainingGate, done: Callable[[], bool]) -> None:
    for _ in range(500):
        gate.tick_once()
        if done():
            return
        time.sleep(0.01)
    raise AssertionError(f"not done: {gate.feedback_message}")


def test_a_provisional_model_is_final_once_the_insertions_collected_since_it_trained_bound_its_error(tmp_path: Path) -> None:
    gate, context, supervisor = provisional_then_collected(tmp_path, [(0.01, -0.008), (-0.012, 0.006), (0.004, 0.01), (-0.006, -0.01), (0.008, 0.0)])
    gate.tick_once()
    assert "judging the model in use on those collected since it trained" in gate.feedback_message
    tick_until(gate, lambda: context.final)
    assert supervisor.started == [10], "no retraining: the model in use is final"
    assert not context.needs_data
    entry = context.state.history[-1]
    assert entry["event"] == "servo_confirmed" and entry["later_insertions"] == 5
    assert entry["estimate"]["insertions"] == 7 and entry["estimate"]["clusters"] == 14
    assert entry["estimate"]["upper_mm"] <= context.recipe.training.rmse_threshold_mm
    assert "5 of them collected after it trained" in entry["why"] and "95% upper bound" in entry["why"]
    saved = json.loads((tmp_path / "servo.json").read_text())
    assert saved["stage"] == FINAL and saved["history"][-1]["event"] == "servo_confirmed"


def test_later_insertions_on_which_the_model_errs_as_on_its_held_out_ones_leave_it_provisional_and_it_retrains(tmp_path: Path) -> None:
    gate, context, supervisor = provisional_then_collected(tmp_path, [(0.04, -0.035), (-0.04, 0.03), (0.035, 0.04), (-0.03, -0.04), (0.04, 0.035)])
    tick_until(gate, lambda: supervisor.started[-1] == 15)
    assert context.servoing and context.state.stage == PROVISIONAL
    assert all(entry["event"] != "servo_confirmed" for entry in context.state.history)
    assert gate.feedback_message == "training on 15 insertions"


def test_a_model_made_final_by_its_servoed_insertions_while_a_retraining_runs_stops_it_and_extends_the_final_one(tmp_path: Path) -> None:
    gate, context, supervisor = provisional_then_collected(tmp_path, [(0.04, -0.035), (-0.04, 0.03), (0.035, 0.04), (-0.03, -0.04), (0.04, 0.035)])
    tick_until(gate, lambda: supervisor.started[-1] == 15)
    in_use = context.state.model
    context.state.model_networks = 1  # one network, as the C2's model on 10 insertions that this happened to
    context.confirm_final({"why": "21 of 21 servoed insertions at the first point"}, "confirmed by its servoed insertions")
    gate.tick_once()  # the monitor's confirmation came between two ticks of the gate
    assert context.final and context.state.model == in_use and not supervisor.running, "the retraining on 15 is stopped"
    tick_until(gate, lambda: len(supervisor.started) == 3)
    assert supervisor.started[-1] == 15 and supervisor.configs[-1].extend_from == str(tmp_path / in_use), \
        "the retraining on 15 was stopped and the ensemble's other networks started on the final model"
    assert "ensemble's other networks" in gate.feedback_message
