"""Motion and gripper leaves."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Steps
from core.backend import CellBackend, InsertionAttempt, MovesInJointSpace
from core.geometry import MM, Pose, Vector
from core.plan import CyclePlan
from core.spiral import spiral_offsets

PoseFn = Callable[[CellBackend], Pose]


def transit_move(backend: CellBackend, target: Pose, joint: bool, blend_m: float = 0.0) -> None:
    """A long move: joint by joint where asked and the backend can, else a line."""
    if joint and isinstance(backend, MovesInJointSpace):
        backend.move_joint(target, blend_m=blend_m)
    else:
        backend.move_linear(target, blend_m=blend_m)


def descend_to(backend: CellBackend, start: Pose, target: Pose, fine_zone_m: float) -> None:
    """From `start` (where the last move ended or ends) down to a pose near the board or a feeder: at
    the transit speed until `fine_zone_m` from it, then at the fine speed (the whole way at the fine
    speed where the zone is 0 or the move shorter)."""
    offset = target.position - start.position
    distance = float(np.linalg.norm(offset))
    if fine_zone_m > 0 and distance > fine_zone_m:  # the fine move blends in as the fast one brakes into the zone
        backend.move_linear(target.with_position(target.position - offset / distance * fine_zone_m), blend_m=fine_zone_m / 2)
    backend.move_linear(target, fine=True)


class MoveTo(BackendAction):
    """A move to a pose computed, when the leaf starts, from the backend's current state: linear
    (at the fine speed where `fine`), or a transit in joint space where `joint` and the cell allows."""

    def __init__(self, name: str, target: PoseFn, fine: bool = False, phase: str | None = None, joint: bool = False,
                 blend_m: float = 0.0, descent: tuple[Pose, float] | None = None) -> None:
        """`blend_m`: the next move blends in this far before the target; `descent`: (where the move
        starts, the fine zone) for a descent that goes fast until the zone."""
        super().__init__(name, phase)
        self._target = target
        self._fine = fine
        self._joint = joint
        self._blend_m = blend_m
        self._descent = descent
        self.running_message = "moving"

    def job(self) -> Callable[[CellBackend], Any]:
        def move(backend: CellBackend) -> None:
            if self._descent is not None:
                descend_to(backend, self._descent[0], self._target(backend), self._descent[1])
            elif self._joint:
                transit_move(backend, self._target(backend), joint=True, blend_m=self._blend_m)
            else:
                backend.move_linear(self._target(backend), fine=self._fine, blend_m=self._blend_m)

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
        above = hover.with_position(hover.position + (self._plan.above_hole.position - self._plan.hover.position))
        self.phase = "transit"
        plan = self._plan
        yield lambda backend: transit_move(backend, above, plan.transit_in_joint_space, plan.blend_m)
        self.phase = "approach"

        def descend(backend: CellBackend) -> tuple[Pose, float]:
            descend_to(backend, above, hover, plan.fine_zone_m)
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
    """Open fully, or to `width_m` (a pre-grasp or a release that moves the fingers no further than needed)."""

    def __init__(self, name: str, phase: str | None = None, width_m: float | None = None) -> None:
        super().__init__(name, phase)
        self._width_m = width_m
        self.running_message = "opening"

    def job(self) -> Callable[[CellBackend], Any]:
        width = self._width_m
        return lambda backend: backend.gripper_open(width)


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
    """After a learning step failed with the part out of its hole: put it back. First where the
    collection labelled from (the success region's centre, where it has one), then where the spiral
    inserted it, then a grid of half the spiral's tolerance out to one tolerance around that point: a
    thin success region (leads bent in different directions) that the arm's repeatability or a slip
    in the fingers moves a few um still contains one of its points. FAILURE when it does not go in."""

    default_phase = "collect"

    def __init__(self, name: str, plan: CyclePlan, tolerance_mm: float) -> None:
        super().__init__(name)
        self._plan = plan
        self._tolerance_m = tolerance_mm * MM
        self.running_message = "re-inserting the part"
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.READ)
        self.blackboard.register_key(keys.LABEL_ORIGIN, access=Access.READ)

    def _points(self) -> list[Vector]:
        inserted = np.asarray(self.blackboard.get(keys.INSERTED_AT), dtype=float)
        label_origin = self.blackboard.get(keys.LABEL_ORIGIN)
        a, b = self._plan.basis
        around = [inserted + x * a + y * b for x, y in spiral_offsets(self._tolerance_m / 2, self._tolerance_m)]
        return ([] if label_origin is None else [np.asarray(label_origin, dtype=float)]) + around

    def steps(self) -> Steps:
        plan = self._plan
        points = self._points()
        for tried, point in enumerate(points, start=1):
            self.feedback_message = f"re-inserting the part: attempt {tried} of at most {len(points)}"
            start = Pose(point, plan.hover.rotation)
            attempt: InsertionAttempt = yield lambda backend, start=start: plan.attempt_at(backend, start)  # type: ignore[misc]
            if attempt.inserted:
                self.feedback_message = f"part back in its hole (attempt {tried})"
                return Status.SUCCESS
        self.fail(f"{self.name}: the part did not go back into its hole after the learning step failed "
                  f"({len(points)} attempts around where it had gone in)")
        return Status.FAILURE
