"""Starts background training when a component has its data, polls it, switches servoing on."""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from py_trees.common import Status

from behaviors.context import LearningLeaf
from core.dataset import DatasetError
from core.error_estimate import Cluster
from core.later_evidence import held_out_and_later
from core.servo_state import (
    confirm_from_later,
    confirmable,
    extension_config,
    judge_extension,
    judge_training,
    look_confidence,
    next_training_at,
    servoing_with_prior,
    training_config,
    training_reason,
    wants_extension,
)
from core.training import TrainingOutcome

logger = logging.getLogger(__name__)


class TrainingGate(LearningLeaf):
    """Runs beside the cycle and never finishes (RUNNING); never blocks. A component with its data
    trains when the context's training queue admits it (one training at a time on a small machine).

    The trainer, not this leaf, owns the training process: it must outlive the cycle in which it
    started, so terminate() leaves it running and the runner stops it at shutdown.

    A training whose executor went away (a Ray cluster shut down or unreachable) changes nothing
    about servoing: the cell goes on as it was, says so once, and trains again when the trainer
    allows (the data was never at fault).

    Before retraining beside a provisional model that is inside the threshold by its figure, the gate
    judges that model on the insertions collected since it trained (a forward pass over their crops,
    on a thread of its own): with its held-out ones they may make it final, and the retraining is
    not needed."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._executor_lost = False
        self._extending = False  # the training running adds the ensemble's other networks to the final model
        self._checker: ThreadPoolExecutor | None = None
        self._check: Future[tuple[list[Cluster], list[Cluster]]] | None = None
        self._checked: tuple[str | None, int] | None = None  # (model, insertions) last judged on later insertions

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self._checker = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{self.name}-check")

    def shutdown(self) -> None:
        if self._checker is not None:
            self._checker.shutdown(wait=True, cancel_futures=True)
            self._checker = None

    def update(self) -> Status:
        context = self.context
        state = context.state
        context.take_registrations()
        outcome = context.trainer.poll()
        if outcome is not None:
            context.training_queue.finished(context.recipe.name)
            if outcome.executor_unavailable:
                self._lost(outcome)
            else:
                self._executor_lost = False
                if self._extending:
                    self._judge_extension(outcome)
                else:
                    self._judge(outcome)
            self._extending = False
        if context.final and context.trainer.running and not self._extending:
            self._stop_superseded()
        if context.final and context.trainer.running and self._extending:
            self.feedback_message = f"servoing on (validation RMSE {state.val_rmse_mm:.4f} mm); training the ensemble's other networks"
        elif context.final and wants_extension(state, context.recipe) and context.trainer.unavailable() is None:
            self._extend_when_admitted()
        elif context.final:
            self.feedback_message = f"servoing on (validation RMSE {state.val_rmse_mm:.4f} mm)"
        elif context.trainer.running:
            self.feedback_message = f"training on {context.trainer.started_on_insertions} insertions"
        elif not context.collection_enabled:
            context.training_queue.withdraw(context.recipe.name)
            self.feedback_message = "dataset unusable: spiral search only"
        elif (why := context.trainer.unavailable()) is not None:
            context.training_queue.withdraw(context.recipe.name)
            self.feedback_message = f"{self._going_on()}: {why}"
        elif self._check is not None:
            self._judge_on_later_insertions()
        else:
            self._train_when_ready()
        return Status.RUNNING

    def _going_on(self) -> str:
        return "servoing provisionally" if self.context.servoing else "spiral search"

    def _lost(self, outcome: TrainingOutcome) -> None:
        context, name = self.context, self.context.recipe.name
        insertions = context.trainer.started_on_insertions
        context.event("training_executor_lost", insertions=insertions, message=outcome.message)
        if self._executor_lost:
            logger.info("%s: training on %d insertions could not run either: %s", name, insertions, outcome.message)
            return
        self._executor_lost = True
        logger.warning("%s: training on %d insertions was lost: %s; the cell goes on by %s and trains again when the "
                       "executor is back", name, insertions, outcome.message, self._going_on())

    def _train_when_ready(self) -> None:
        context, name = self.context, self.context.recipe.name
        state, queue = context.state, context.training_queue
        count, crashed_at = context.collected, state.last_training_failed_at
        train_at = next_training_at(state, context.recipe)
        ready = count >= train_at and count > state.trained_on_insertions and (crashed_at is None or count > crashed_at)
        if not ready:
            queue.withdraw(name)
            servoing = ""
            if context.servoing:
                pending = ""
                if confirmable(state, context.recipe):
                    hits, servoed = state.servoed.get("first_points", 0), state.servoed.get("insertions", 0)
                    pending = (f", not with {look_confidence(context.recipe) or 0:.0%} confidence; "
                               f"{hits} of {servoed} servoed at the first point")
                servoing = f"servoing provisionally (validation RMSE {state.val_rmse_mm:.4f} mm{pending}), "
            if servoing_with_prior(state) and state.prior is not None:
                servoing = f"servoing provisionally with the prior v{state.prior['version']} (estimated {state.val_rmse_mm:.4f} mm), "
            early = f" (a first model at {train_at})" if train_at < state.required_insertions else ""
            self.feedback_message = f"{servoing}collecting: {count}/{state.required_insertions} insertions{early}"
            return
        if confirmable(state, context.recipe) and self._checked != (state.model, count) and self._start_later_check(count):
            return
        if not queue.admit(name):
            busy = ", ".join(sorted(queue.running)) or "-"
            self.feedback_message = f"{count} insertions: waiting to train (place {queue.position(name)} in the queue; training now: {busy})"
            return
        try:
            config = training_config(state, context.recipe, context.component_dir, count)
            model_dir = context.trainer.start(config, count)
        except BaseException:
            queue.finished(name)
            raise
        context.event("training_started", insertions=count, model_dir=str(model_dir), init_from=config.init_from)
        continuing = "" if config.init_from is None else f", continuing the model trained on {state.model_insertions}"
        if state.prior is not None and config.init_from == str(context.component_dir / str(state.prior["model"])):
            continuing = f", starting from the prior v{state.prior['version']}"
        self.feedback_message = f"training on {count} insertions{continuing}"

    def _start_later_check(self, count: int) -> bool:
        """Judge the model in use on the insertions collected since it trained, in the background
        (False: nothing to judge it on, train now)."""
        context, state = self.context, self.context.state
        self._checked = (state.model, count)
        if self._checker is None or context.predictor is None or state.model is None:
            return False
        model_dir = (context.component_dir / state.model).parent
        collected = context.dataset.insertion_ids()
        self._check = self._checker.submit(held_out_and_later, context.predictor, model_dir, Path(context.dataset.root),
                                           context.crop_parameters, collected)
        self.feedback_message = f"{count} insertions: judging the model in use on those collected since it trained"
        return True

    def _judge_on_later_insertions(self) -> None:
        context, state, name = self.context, self.context.state, self.context.recipe.name
        check = self._check
        if check is None or not check.done():
            self.feedback_message = f"{context.collected} insertions: judging the model in use on those collected since it trained"
            return
        self._check = None
        try:
            held_out, later = check.result()
        except (DatasetError, OSError) as exc:
            logger.warning("%s: could not judge the model in use on the insertions collected since it trained (%s); retraining", name, exc)
            context.event("later_check_failed", message=str(exc))
            return
        confirmed, estimate = confirm_from_later(state, context.recipe, held_out, later)
        if confirmed is not None:
            context.confirm_final(confirmed, "confirmed on the insertions collected since it trained")
            logger.info("%s: final: %s", name, confirmed["why"])
            self.feedback_message = f"final: {confirmed['why']}"
        elif estimate is not None:
            context.event("later_check", model=state.model, estimate=estimate.as_dict(),
                          why=f"{estimate.describe()}: not within {context.recipe.training.rmse_threshold_mm} mm")
            logger.info("%s: the model in use on the insertions collected since it trained: %s; retraining", name, estimate.describe())

    def _stop_superseded(self) -> None:
        """The model in use went final while a training on more insertions ran (the monitor confirmed it by
        its servoed insertions): that training is no longer wanted, and the ensemble's other networks train
        on the final model instead."""
        context, name = self.context, self.context.recipe.name
        insertions = context.trainer.started_on_insertions
        context.trainer.stop()
        context.training_queue.finished(name)
        context.event("training_stopped", insertions=insertions, reason="the model in use went final while it trained")
        logger.info("%s: the model in use went final while a training on %d insertions ran: that training is stopped",
                    name, insertions)

    def _extend_when_admitted(self) -> None:
        context, name, state = self.context, self.context.recipe.name, self.context.state
        if not context.training_queue.admit(name):
            self.feedback_message = f"servoing on (validation RMSE {state.val_rmse_mm:.4f} mm); waiting to train the ensemble's other networks"
            return
        try:
            config = extension_config(state, context.recipe, context.component_dir)
            model_dir = context.trainer.start(config, context.collected)
        except BaseException:
            context.training_queue.finished(name)
            raise
        self._extending = True
        context.event("training_started", insertions=context.collected, model_dir=str(model_dir), extend_from=config.extend_from)
        self.feedback_message = f"servoing on (validation RMSE {state.val_rmse_mm:.4f} mm); training the ensemble's other networks"

    def _judge_extension(self, outcome: TrainingOutcome) -> None:
        context, name = self.context, self.context.recipe.name
        if outcome.ok and context.tracker is not None:
            context.tracker.training_finished(name, outcome.model_dir, context.trainer.started_on_insertions)
        decision = judge_extension(context.state, context.component_dir, context.recipe, outcome, context.load_model)
        context.apply(decision)
        if decision.outcome == "extended":
            if context.tracker is not None:
                context.tracker.switched_on(name, outcome.model_dir, str(context.state.stage), "the ensemble's other networks added",
                                            decision.figures)
            context.event("model_extended", **decision.figures)
            logger.info("%s: %s", name, decision.message)
        else:
            context.event("model_not_extended", message=decision.message, **decision.figures)
            logger.warning("%s: %s", name, decision.message)

    def _judge(self, outcome: TrainingOutcome) -> None:
        context, name = self.context, self.context.recipe.name
        reason = training_reason(context.state)
        if outcome.ok and context.tracker is not None:
            context.tracker.training_finished(name, outcome.model_dir, context.trainer.started_on_insertions)
        decision = judge_training(
            context.state, context.component_dir, context.recipe, context.trainer.started_on_insertions, outcome,
            context.load_model,
        )
        context.apply(decision)
        if decision.outcome in ("enabled", "provisional") and context.tracker is not None:
            context.tracker.switched_on(name, outcome.model_dir, str(context.state.stage), reason, decision.figures)
        if decision.outcome == "failed":
            logger.error("%s: %s; the cell keeps inserting with spiral search", name, decision.message)
            context.event("training_failed", insertions=decision.insertions, message=decision.message)
        elif decision.outcome == "rejected":
            logger.error("%s: %s", name, decision.message)
            context.event("model_rejected", message=decision.message, **decision.figures)
        elif decision.outcome == "enabled":
            context.event("servo_enabled", **decision.figures)
            logger.info("%s: servoing enabled, %s", name, decision.message)
        elif decision.outcome == "provisional":
            context.event("servo_provisional", required=context.state.required_insertions, **decision.figures)
            logger.info("%s: %s", name, decision.message)
        elif decision.outcome == "kept":
            context.event("model_kept", required=context.state.required_insertions, **decision.figures)
            logger.info("%s: %s", name, decision.message)
        else:
            context.event("more_data_requested", required=context.state.required_insertions, **decision.figures)
            logger.info("%s: %s", name, decision.message)
