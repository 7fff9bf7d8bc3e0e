"""Condition and bookkeeping leaves that never touch the robot."""

from __future__ import annotations

from typing import Any

import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import ServoContext


class ServoEnabled(py_trees.behaviour.Behaviour):
    """SUCCESS when learned visual servoing is switched on for this component (its ServoContext
    says so; a tree set up without one, as for `--no-learning`, never servoes)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._context: ServoContext | None = None

    def setup(self, **kwargs: Any) -> None:
        context = kwargs.get("servo")
        self._context = context if isinstance(context, ServoContext) else None

    def update(self) -> Status:
        if self._context is None:
            self.feedback_message = "learning off: spiral search only"
            return Status.FAILURE
        if self._context.servoing:
            self.feedback_message = "servoing on"
            return Status.SUCCESS
        self.feedback_message = "no validated model: spiral search only"
        return Status.FAILURE


class ReportRejected(py_trees.behaviour.Behaviour):
    """Ends a failed cycle: the part is in the reject bin; FAILURE carries the reason upward."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(keys.FAILURE_REASON, access=Access.READ)

    def update(self) -> Status:
        reason = self.blackboard.get(keys.FAILURE_REASON) or "insertion failed"
        self.feedback_message = f"part rejected: {reason}"
        return Status.FAILURE


class NoteLearningFailure(py_trees.behaviour.Behaviour):
    """After a successful insertion, a learning step failed: keep why, for the cycle's record (the
    insertion itself stays a success)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(keys.FAILURE_REASON, access=Access.WRITE)
        self.blackboard.register_key(keys.LEARNING_FAILURE, access=Access.WRITE)

    def update(self) -> Status:
        reason = self.blackboard.get(keys.FAILURE_REASON) or "learning step failed"
        self.blackboard.set(keys.LEARNING_FAILURE, reason)
        self.blackboard.set(keys.FAILURE_REASON, None)  # the insertion did not fail
        self.feedback_message = f"learning failed, the insertion stands: {reason}"
        return Status.SUCCESS
