"""Motion and gripper leaves."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Steps
from core.backend import CellBackend, InsertionAttempt
from core.geometry import Pose
from core.plan import CyclePlan

PoseFn = Callable[[CellBackend], Pose]


class MoveTo(BackendAction):
    """Linear move to a pose computed, when the leaf starts, from the backend's current state."""

    def __init__(self, name: str, target: PoseFn, fine: bool = False, phase: str | None = None) -> None:
        super().__init__(name, phase)
        self._target = target
        self._fine = fine
        self.running_message = "moving"

    def job(self) -> Callable[[CellBackend], Any]:
        def move(backend: CellBackend) -> None:
            backend.move_linear(self._target(backend), fine=self._fine)

        return move


def fixed(pose: Pose) -> PoseFn:
    return lambda _backend: pose


def retreat_along(plan: CyclePlan, height_m: float) -> PoseFn:
    """From wherever the TCP is, back out against the insertion direction to a transit height."""

    def target(backend: CellBackend) -> Pose:
        tcp = backend.tcp_pose()
        above_contact = float((plan.contact.position - tcp.position) @ plan.direction)
        return tcp.with_position(tcp.position + plan.direction * (above_contact - height_m))

    return target


class MoveAboveHole(BackendAction):
    """Transit to the nominal hole plus the cycle's approach offset, then down to hover height.

    Writes where the insertion starts and when (the paper's insertion time starts here)."""

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self.running_message = "moving above the hole"
        self.blackboard.register_key(keys.APPROACH_OFFSET, access=Access.READ)
        self.blackboard.register_key(keys.APPROACH_START, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_START, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTION_STARTED_S, access=Access.WRITE)

    def steps(self) -> Steps:
        offset = self.blackboard.get(keys.APPROACH_OFFSET)
        offset = np.zeros(2) if offset is None else np.asarray(offset, dtype=float)
        hover = self._plan.hover_with_offset(offset)
        transit = hover.with_position(hover.position + (self._plan.above_hole.position - self._plan.hover.position))
        self.phase = "transit"
        yield lambda backend: backend.move_linear(transit)
        self.phase = "approach"

        def descend(backend: CellBackend) -> tuple[Pose, float]:
            backend.move_linear(hover, fine=True)
            backend.zero_force_sensor()
            return hover, backend.now()

        result = yield descend
        return self.finish(result)

    def finish(self, result: tuple[Pose, float]) -> Status:
        hover, started = result
        self.blackboard.set(keys.APPROACH_START, hover)
        self.blackboard.set(keys.SEARCH_START, hover)
        self.blackboard.set(keys.INSERTION_STARTED_S, started)
        self.feedback_message = "above the hole"
        return Status.SUCCESS


class OpenGripper(BackendAction):
    def __init__(self, name: str, phase: str | None = None) -> None:
        super().__init__(name, phase)
        self.running_message = "opening"

    def job(self) -> Callable[[CellBackend], Any]:
        return lambda backend: backend.gripper_open()


class CloseGripper(BackendAction):
    """Close on the part; FAILURE when the gripper reports that it holds nothing."""

    default_phase = "grasp"

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.running_message = "closing"
        self.blackboard.register_key(keys.GRASP_ATTEMPTS, access=Access.WRITE)

    def job(self) -> Callable[[CellBackend], Any]:
        return lambda backend: backend.gripper_close()

    def finish(self, result: bool) -> Status:
        attempt = int(self.blackboard.get(keys.GRASP_ATTEMPTS) or 0) + 1
        self.blackboard.set(keys.GRASP_ATTEMPTS, attempt)
        if not result:
            self.fail(f"grasp failed: the gripper closed on nothing (attempt {attempt})")
            return Status.FAILURE
        self.feedback_message = f"holding the part (attempt {attempt})"
        return Status.SUCCESS


class ReinsertPart(BackendAction):
    """After a learning step failed with the part out of its hole: put it back where the spiral
    inserted it (one guarded attempt there); FAILURE when it does not go in."""

    default_phase = "collect"

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self.running_message = "re-inserting the part"
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.READ)

    def job(self) -> Callable[[CellBackend], Any]:
        point = Pose(np.asarray(self.blackboard.get(keys.INSERTED_AT), dtype=float), self._plan.hover.rotation)
        plan = self._plan
        return lambda backend: plan.attempt_at(backend, point)

    def finish(self, result: InsertionAttempt) -> Status:
        if not result.inserted:
            self.fail(f"{self.name}: the part did not go back into its hole after the learning step failed")
            return Status.FAILURE
        self.feedback_message = "part back in its hole"
        return Status.SUCCESS
