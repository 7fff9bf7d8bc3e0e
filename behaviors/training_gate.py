"""Starts background training when a component has its data, polls it, flips the servo flag."""

from __future__ import annotations

import logging
from typing import Any

import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import ServoContext, context_from
from cell.recipe import Recipe
from cell.servo_state import apply_training_result
from cell.training import TrainingOutcome
from models.inference import ServoModel
from models.regressor import ModelError
from models.train import CHECKPOINT, TrainConfig

logger = logging.getLogger(__name__)


def train_config(context: ServoContext) -> TrainConfig:
    return train_config_for(context.recipe, context.state.validation_from)


def train_config_for(recipe: Recipe, validation_from: int | None = None) -> TrainConfig:
    training = recipe.training
    return TrainConfig(
        component=recipe.name,
        recipe_hash=recipe.appearance_hash(),
        crop_size_px=recipe.servo.crop_size_px,
        crop_span_mm=recipe.servo.crop_span_mm,
        architecture=training.architecture,
        weights=training.weights,
        learning_rate=training.learning_rate,
        batch_size=training.batch_size,
        max_epochs=training.max_epochs,
        patience=training.patience,
        max_minutes=training.max_minutes,
        validation_insertions=training.validation_insertions,
        validation_from=validation_from,
        seed=training.seed,
    )


class TrainingGate(py_trees.behaviour.Behaviour):
    """Runs beside the cycle and never finishes (RUNNING); never blocks.

    The supervisor, not this leaf, owns the training process: it must outlive the cycle in which it
    started, so terminate() leaves it running and the runner stops it at shutdown."""

    def __init__(self, name: str, component: str) -> None:
        super().__init__(name)
        self._component = component
        self._context: ServoContext | None = None
        self.blackboard = self.attach_blackboard_client(name=name)
        self._enabled_key = keys.servo_enabled_key(component)
        self._count_key = keys.data_count_key(component)
        self._required_key = keys.data_required_key(component)
        self._status_key = keys.training_status_key(component)
        self.blackboard.register_key(self._enabled_key, access=Access.WRITE)
        self.blackboard.register_key(self._count_key, access=Access.READ)
        self.blackboard.register_key(self._required_key, access=Access.WRITE)
        self.blackboard.register_key(self._status_key, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        self._context = context_from(self.name, kwargs)

    def _set_status(self, text: str) -> None:
        self.feedback_message = text
        if not self.blackboard.exists(self._status_key) or self.blackboard.get(self._status_key) != text:
            self.blackboard.set(self._status_key, text)

    def update(self) -> Status:
        context = self._context
        if context is None:
            return Status.FAILURE
        state = context.state
        outcome = context.supervisor.poll()
        if outcome is not None:
            self._handle(outcome)
        if state.enabled:
            self._set_status(f"servoing on (validation RMSE {state.val_rmse_mm:.4f} mm)")
            return Status.RUNNING
        if context.supervisor.running:
            self._set_status(f"training on {context.supervisor.started_on_insertions} insertions")
            return Status.RUNNING
        count = int(self.blackboard.get(self._count_key)) if self.blackboard.exists(self._count_key) else 0
        if not context.collection_enabled:
            self._set_status("dataset unusable: spiral search only")
            return Status.RUNNING
        crashed_at = state.last_training_failed_at
        if count >= state.required_insertions and count > state.trained_on_insertions and (crashed_at is None or count > crashed_at):
            model_dir = context.supervisor.start(train_config(context).model_dump_json(), count)
            context.event("training_started", insertions=count, model_dir=str(model_dir))
            self._set_status(f"training on {count} insertions")
        else:
            self._set_status(f"collecting: {count}/{state.required_insertions} insertions")
        return Status.RUNNING

    def _handle(self, outcome: TrainingOutcome) -> None:
        context = self._context
        assert context is not None
        state = context.state
        insertions = context.supervisor.started_on_insertions
        if not outcome.ok or outcome.metrics is None:
            logger.error("%s: %s; the cell keeps inserting with spiral search", self._component, outcome.message)
            state.last_training_failed_at = insertions
            state.history.append({"event": "training_failed", "insertions": insertions, "message": outcome.message})
            context.event("training_failed", insertions=insertions, message=outcome.message)
            state.save(context.component_dir)
            return
        rmse = float(outcome.metrics["val_rmse_mm"])
        threshold = context.recipe.training.rmse_threshold_mm
        checkpoint = outcome.model_dir / CHECKPOINT
        entry = {"insertions": insertions, "val_rmse_mm": rmse, "threshold_mm": threshold, "model_dir": str(outcome.model_dir)}
        if rmse <= threshold:
            try:
                model = ServoModel.load(checkpoint, context.crop_parameters, context.recipe.appearance_hash())
            except ModelError as exc:
                logger.error("%s: %s", self._component, exc)
                state.last_training_failed_at = insertions
                context.event("model_rejected", message=str(exc), **entry)
                state.save(context.component_dir)
                return
            context.model = model
        decision = apply_training_result(
            state, context.component_dir, insertions, rmse, threshold, context.recipe.collection.more_insertions, checkpoint
        )
        if decision == "enabled":
            context.event("servo_enabled", **entry)
            self.blackboard.set(self._enabled_key, True)
            logger.info("%s: servoing enabled, validation RMSE %.4f mm <= %.4f mm", self._component, rmse, threshold)
        else:
            self.blackboard.set(self._required_key, state.required_insertions)
            context.event("more_data_requested", required=state.required_insertions, **entry)
            logger.info(
                "%s: validation RMSE %.4f mm > %.4f mm: collecting up to %d insertions",
                self._component, rmse, threshold, state.required_insertions,
            )
        state.save(context.component_dir)
