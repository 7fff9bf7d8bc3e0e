"""The drift monitor leaf: after each servoed insertion, judge whether the model still fits."""

from __future__ import annotations

from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import ServoContext, context_from
from cell.drift import Observation, judge
from cell.geometry import MM, project_inplane
from cell.plan import CyclePlan
from cell.servo_state import disable_for_drift


class MonitorServo(py_trees.behaviour.Behaviour):
    """Always SUCCESS (never blocks): records how far the servoed position was from where the spiral
    inserted and, on drift, turns servoing off and asks for new data (DESIGN: continuous learning)."""

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self._context: ServoContext | None = None
        self.blackboard = self.attach_blackboard_client(name=name)
        for key in (keys.SEARCH_START, keys.INSERTED_AT, keys.ATTEMPTS, keys.SERVO_ITERATIONS):
            self.blackboard.register_key(key, access=Access.READ)
        self.blackboard.register_key(keys.MONITOR_VERDICT, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        self._context = context_from(self.name, kwargs)
        name = self._context.recipe.name
        self._enabled_key, self._required_key = keys.servo_enabled_key(name), keys.data_required_key(name)
        self.blackboard.register_key(self._enabled_key, access=Access.WRITE)
        self.blackboard.register_key(self._required_key, access=Access.WRITE)

    def update(self) -> Status:
        context = self._context
        if context is None:
            return Status.FAILURE
        iterations = self.blackboard.get(keys.SERVO_ITERATIONS)
        if not iterations or not context.state.enabled:
            self.feedback_message = "no servoing this cycle"
            return Status.SUCCESS
        start, inserted = self.blackboard.get(keys.SEARCH_START), self.blackboard.get(keys.INSERTED_AT)
        offset = float(np.linalg.norm(project_inplane(np.asarray(inserted) - start.position, self._plan.direction))) / MM
        state, recipe = context.state, context.recipe
        number = state.monitor[-1]["cycle"] + 1 if state.monitor else 0
        observation = Observation(number, round(offset, 5), int(self.blackboard.get(keys.ATTEMPTS)) == 1)
        state.monitor = [*state.monitor, observation.__dict__][-recipe.monitor.window :]
        verdict = judge([Observation(**o) for o in state.monitor], recipe.monitor, state.val_rmse_mm or 0.0,
                        recipe.insertion_tolerance_mm)
        figures = verdict.as_dict()
        state.monitor_verdict = figures
        self.blackboard.set(keys.MONITOR_VERDICT, figures)
        self.feedback_message = verdict.reason
        if verdict.drift:
            count = len(context.dataset.insertion_ids())
            disable_for_drift(state, count, recipe.monitor.recollect_insertions, figures)
            context.model = None
            self.blackboard.set(self._enabled_key, False)
            self.blackboard.set(self._required_key, state.required_insertions)
            context.event("drift_detected", insertions=count, required=state.required_insertions, **figures)
            self.feedback_message = f"{verdict.reason}: servoing off, collecting {recipe.monitor.recollect_insertions} more"
        state.save(context.component_dir)
        return Status.SUCCESS
