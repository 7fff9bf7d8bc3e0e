"""Spiral search: one guarded insertion attempt per tick at isometric-grid points."""

from __future__ import annotations

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import FAILED, PENDING, BackendAction
from cell.backend import CellBackend, InsertionAttempt
from cell.geometry import MM, Pose
from cell.plan import CyclePlan
from cell.recipe import SpiralSearch as SpiralParameters
from cell.spiral import spiral_offsets


class SpiralSearch(BackendAction):
    """Attempts at start + offsets, nearest first; SUCCESS on insertion, FAILURE when exhausted."""

    def __init__(self, name: str, plan: CyclePlan, parameters: SpiralParameters) -> None:
        super().__init__(name)
        self._plan = plan
        self._offsets = spiral_offsets(parameters.tolerance_mm * MM, parameters.search_radius_mm * MM)
        self._radius_mm = parameters.search_radius_mm
        self._start: Pose | None = None
        self._index = 0
        self.blackboard.register_key(keys.SEARCH_START, access=Access.READ)
        self.blackboard.register_key(keys.ATTEMPTS, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTED_S, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_STARTED_S, access=Access.WRITE)

    @property
    def pattern_size(self) -> int:
        return len(self._offsets)

    def initialise(self) -> None:
        start = self.blackboard.get(keys.SEARCH_START)
        self._start = start if start is not None else self._plan.hover
        self._index = 0
        self._future = None
        self.blackboard.set(keys.ATTEMPTS, 0)

    def _point(self, index: int) -> Pose:
        assert self._start is not None
        offset = self._offsets[index]
        shift = offset[0] * self._plan.basis[0] + offset[1] * self._plan.basis[1]
        return self._start.with_position(self._start.position + shift)

    def _submit(self) -> None:
        if self._worker is None:
            raise RuntimeError(f"{self.name}: setup() was not called")
        point, plan = self._point(self._index), self._plan

        def attempt(backend: CellBackend) -> tuple[InsertionAttempt, float, float]:
            started = backend.now()
            return plan.attempt_at(backend, point), started, backend.now()

        self._future = self._worker.submit(attempt)
        self.feedback_message = f"attempt {self._index + 1}/{self.pattern_size}"

    def update(self) -> Status:
        if self._future is None:
            self._submit()
            return Status.RUNNING
        result = self.poll_job()
        if result is PENDING:
            return Status.RUNNING
        if result is FAILED:
            return Status.FAILURE
        attempt, started_s, finished_s = result
        if self._index == 0:
            self.blackboard.set(keys.SEARCH_STARTED_S, started_s)
        self.blackboard.set(keys.ATTEMPTS, self._index + 1)
        if attempt.inserted:
            point = self._point(self._index)
            distance_mm = float(np.linalg.norm(point.position - self._point(0).position)) / MM
            self.blackboard.set(keys.INSERTED_AT, point.position)
            self.blackboard.set(keys.INSERTED_S, finished_s)
            self.feedback_message = f"inserted at attempt {self._index + 1}, {distance_mm:.3f} mm from the start"
            return Status.SUCCESS
        self._index += 1
        if self._index >= self.pattern_size:
            self.fail(f"spiral search exhausted: {self.pattern_size} attempts within {self._radius_mm} mm, no insertion")
            return Status.FAILURE
        self._submit()
        return Status.RUNNING
