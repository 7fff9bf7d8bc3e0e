"""Condition and bookkeeping leaves that never touch the robot."""

from __future__ import annotations

import py_trees
from py_trees.common import Access, Status

from behaviors import keys


class ServoEnabled(py_trees.behaviour.Behaviour):
    """SUCCESS when learned visual servoing is switched on for this component."""

    def __init__(self, name: str, component: str) -> None:
        super().__init__(name)
        self._key = keys.servo_enabled_key(component)
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(self._key, access=Access.READ)

    def update(self) -> Status:
        enabled = bool(self.blackboard.get(self._key)) if self.blackboard.exists(self._key) else False
        self.feedback_message = "servoing on" if enabled else "no validated model: spiral search only"
        return Status.SUCCESS if enabled else Status.FAILURE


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
