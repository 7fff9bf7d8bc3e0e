"""The drift monitor leaf: after each servoed insertion, judge whether the model still fits."""

from __future__ import annotations

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import LearningLeaf
from core.drift import Observation, judge, judge_prior, judge_provisional
from core.geometry import MM, inplane_distance
from core.plan import CyclePlan
from core.servo_state import confirm_from_servoing, count_servoed, provisional_limit_mm, servoing_with_prior


class MonitorServo(LearningLeaf):
    """Never blocks: records how far the servoed position was from where the spiral inserted and, on
    drift, turns servoing off and asks for new data (docs/learning.md: drift monitoring). SUCCESS unless its
    state cannot be saved (FAILURE with the reason: a learning failure, not an insertion failure)."""

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self.blackboard = self.attach_blackboard_client(name=name)
        for key in (keys.APPROACH_START, keys.SEARCH_START, keys.INSERTED_AT, keys.ATTEMPTS, keys.SERVO_ITERATIONS):
            self.blackboard.register_key(key, access=Access.READ)
        self.blackboard.register_key(keys.MONITOR_VERDICT, access=Access.WRITE)
        self.blackboard.register_key(keys.FAILURE_REASON, access=Access.WRITE)

    def update(self) -> Status:
        context = self.context
        iterations = self.blackboard.get(keys.SERVO_ITERATIONS)
        if not iterations or not context.servoing:
            self.feedback_message = "no servoing this cycle"
            return Status.SUCCESS
        servoed_by = iterations[-1].get("model")
        if servoed_by != context.state.model:  # the gate switched models during this cycle
            self.feedback_message = f"servoed by {servoed_by}, no longer in use: not judged"
            return Status.SUCCESS
        start, inserted = self.blackboard.get(keys.SEARCH_START), self.blackboard.get(keys.INSERTED_AT)
        offset = inplane_distance(np.asarray(inserted) - start.position, self._plan.direction) / MM
        approach = self.blackboard.get(keys.APPROACH_START)
        without = None if approach is None else round(inplane_distance(np.asarray(inserted) - approach.position, self._plan.direction) / MM, 5)
        state, recipe = context.state, context.recipe
        number = state.monitor[-1]["cycle"] + 1 if state.monitor else 0
        observation = Observation(number, round(offset, 5), int(self.blackboard.get(keys.ATTEMPTS)) == 1, without)
        state.monitor = [*state.monitor, observation.__dict__][-recipe.monitor.window :]
        count_servoed(state, observation.first_point)
        provisional = not context.final
        observations = [Observation(**o) for o in state.monitor]
        if provisional and servoing_with_prior(state):
            verdict = judge_prior(observations, recipe.monitor, provisional_limit_mm(recipe), recipe.spiral.tolerance_mm / 2)
        elif provisional:
            verdict = judge_provisional(observations, recipe.monitor, provisional_limit_mm(recipe))
        else:
            verdict = judge(observations, recipe.monitor, state.val_rmse_mm or 0.0, recipe.insertion_tolerance_mm)
        figures = verdict.as_dict()
        state.monitor_verdict = figures
        self.blackboard.set(keys.MONITOR_VERDICT, figures)
        self.feedback_message = verdict.reason
        try:
            if verdict.drift and provisional:
                context.withdraw_provisional(figures)
                context.event("provisional_withdrawn", insertions=context.collected, **figures)
                self.feedback_message = f"provisional model does not pay ({verdict.reason}): servoing off until the next training"
            elif verdict.drift:
                context.disable_for_drift(figures)
                context.event("drift_detected", insertions=context.collected, required=state.required_insertions, **figures)
                self.feedback_message = f"{verdict.reason}: servoing off, collecting {recipe.monitor.recollect_insertions} more"
            elif provisional and (confirmed := confirm_from_servoing(state, recipe)) is not None:
                context.confirm_final(confirmed, "confirmed by its servoed insertions")
                self.feedback_message = f"final: {confirmed['why']}"
            else:
                state.save(context.component_dir)
        except OSError as exc:
            reason = f"{self.name}: could not save the servo state: {exc}"
            self.feedback_message = reason
            self.blackboard.set(keys.FAILURE_REASON, reason)
            return Status.FAILURE
        return Status.SUCCESS
