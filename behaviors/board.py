"""Leaves of a board job's tree: is the component already on the board, when did its cycle begin."""

from __future__ import annotations

import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Job


class AlreadyOnBoard(py_trees.behaviour.Behaviour):
    """SUCCESS when the component is already in its holes on this board (a resumed board)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(keys.ON_BOARD, access=Access.READ)

    def update(self) -> Status:
        if self.blackboard.get(keys.ON_BOARD):
            self.feedback_message = "already on this board"
            return Status.SUCCESS
        self.feedback_message = "not on this board yet"
        return Status.FAILURE


class StartCycleClock(BackendAction):
    """Notes the cell clock at which the component's cycle begins (its share of the board time)."""

    running_message = "reading the cell clock"

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.blackboard.register_key(keys.CYCLE_STARTED_S, access=Access.WRITE)

    def job(self) -> Job:
        return lambda backend: backend.now()

    def finish(self, result: float) -> Status:
        self.blackboard.set(keys.CYCLE_STARTED_S, float(result))
        self.feedback_message = f"cycle started at {result:.2f} s"
        return Status.SUCCESS
