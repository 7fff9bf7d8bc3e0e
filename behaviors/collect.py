"""Self-supervised data collection after a successful insertion (paper, Sec. III-C)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import FAILED, PENDING, BackendAction
from behaviors.context import ServoContext, context_from
from cell.backend import CellBackend, InsertionAttempt
from cell.geometry import MM, Pose, Vector
from cell.plan import CyclePlan
from cell.servo_geometry import normalize


class NeedsData(py_trees.behaviour.Behaviour):
    """SUCCESS while the component has fewer committed insertions than it needs."""

    def __init__(self, name: str, component: str) -> None:
        super().__init__(name)
        self._count_key = keys.data_count_key(component)
        self._required_key = keys.data_required_key(component)
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(self._count_key, access=Access.READ)
        self.blackboard.register_key(self._required_key, access=Access.READ)

    def update(self) -> Status:
        count = int(self.blackboard.get(self._count_key)) if self.blackboard.exists(self._count_key) else 0
        required = int(self.blackboard.get(self._required_key)) if self.blackboard.exists(self._required_key) else 0
        self.feedback_message = f"{count}/{required} insertions collected"
        return Status.SUCCESS if count < required else Status.FAILURE


class RefineCenter(BackendAction):
    """Probe the success region's extent along +-a and +-b (bisection); label from its centre.

    A spiral success lies anywhere in the clearance, mostly at its edge nearest the start; the
    midpoint of the region's extent along two axes is its centre to within tol / 2^steps."""

    def __init__(self, name: str, plan: CyclePlan, tolerance_mm: float, steps: int, enabled: bool = True) -> None:
        super().__init__(name)
        self._plan = plan
        self._reach = tolerance_mm * MM
        self._steps = steps
        self._enabled = enabled
        self._origin: Vector | None = None
        self._axis = 0
        self._lo = self._hi = 0.0
        self._step = 0
        self._extents: list[float] = []
        self._probe_distance = 0.0
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.READ)
        self.blackboard.register_key(keys.LABEL_ORIGIN, access=Access.WRITE)

    def _directions(self) -> list[Vector]:
        a, b = self._plan.basis
        return [a, -a, b, -b]

    def initialise(self) -> None:
        self._origin = np.asarray(self.blackboard.get(keys.INSERTED_AT), dtype=float)
        self._axis, self._step, self._extents = 0, 0, []
        self._lo, self._hi = 0.0, self._reach
        self._future = None

    def _submit(self, distance: float) -> None:
        assert self._worker is not None and self._origin is not None
        self._probe_distance = distance
        point = Pose(self._origin + self._directions()[self._axis] * distance, self._plan.hover.rotation)
        plan = self._plan
        self._future = self._worker.submit(lambda backend: plan.attempt_at(backend, point))
        self.feedback_message = f"probing axis {self._axis + 1}/4 at {distance / MM:.4f} mm"

    def update(self) -> Status:
        if self._origin is None or not np.all(np.isfinite(self._origin)):
            self.fail(f"{self.name}: no successful insertion to refine")
            return Status.FAILURE
        if not self._enabled:
            self.blackboard.set(keys.LABEL_ORIGIN, self._origin)
            self.feedback_message = "refinement off: labels from the spiral's success point"
            return Status.SUCCESS
        if self._future is None:
            self._submit(self._hi)  # the far end first: inside means the region reaches that far
            return Status.RUNNING
        attempt = self.poll_job()
        if attempt is PENDING:
            return Status.RUNNING
        if attempt is FAILED:
            return Status.FAILURE
        assert isinstance(attempt, InsertionAttempt)
        if self._step == 0 and attempt.inserted:
            self._lo = self._hi
        elif self._step > 0:
            if attempt.inserted:
                self._lo = self._probe_distance
            else:
                self._hi = self._probe_distance
        self._step += 1
        if self._step <= self._steps and self._lo < self._hi:
            self._submit((self._lo + self._hi) / 2)
            return Status.RUNNING
        self._extents.append((self._lo + self._hi) / 2)
        self._axis += 1
        if self._axis < 4:
            self._step, self._lo, self._hi = 0, 0.0, self._reach
            self._submit(self._hi)
            return Status.RUNNING
        a, b = self._plan.basis
        plus_a, minus_a, plus_b, minus_b = self._extents
        centre = self._origin + a * (plus_a - minus_a) / 2 + b * (plus_b - minus_b) / 2
        self.blackboard.set(keys.LABEL_ORIGIN, centre)
        shift_mm = float(np.linalg.norm(centre - self._origin)) / MM
        self.feedback_message = (
            f"centre {shift_mm:.4f} mm from the success point (extent a {(plus_a + minus_a) / MM:.3f}, "
            f"b {(plus_b + minus_b) / MM:.3f} mm)"
        )
        return Status.SUCCESS


class CollectData(BackendAction):
    """Visit sampled TCP positions around the label origin, capture and label every camera, re-insert,
    then commit the insertion to the dataset in one atomic step. One sample per tick."""

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self._context: ServoContext | None = None
        self._pending: Any = None
        self._positions: list[Vector] = []
        self._index = -1
        self.blackboard.register_key(keys.LABEL_ORIGIN, access=Access.READ)
        self.blackboard.register_key(keys.COLLECTED, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTION_STARTED_S, access=Access.READ)

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self._context = context_from(self.name, kwargs)
        count_key = keys.data_count_key(self._context.recipe.name)
        self.blackboard.register_key(count_key, access=Access.WRITE)

    def _sample_positions(self, origin: Vector) -> list[Vector]:
        assert self._context is not None
        collection = self._context.recipe.collection
        rng = self._context.sample_rng
        a, b = self._plan.basis
        contact_origin = origin + self._plan.direction * self._plan.hover_clearance_m
        positions = []
        for _ in range(collection.samples_per_insertion):
            angle = rng.uniform(0.0, 2 * math.pi)
            magnitude = rng.uniform(0.0, collection.max_inplane_offset_mm) * MM
            lift = rng.uniform(0.05, max(collection.max_axial_offset_mm, 0.1)) * MM
            inplane = (math.cos(angle) * a + math.sin(angle) * b) * magnitude
            positions.append(contact_origin + inplane - self._plan.direction * lift)
        return positions

    def initialise(self) -> None:
        assert self._context is not None
        origin = np.asarray(self.blackboard.get(keys.LABEL_ORIGIN), dtype=float)
        self._origin = origin
        self._positions = self._sample_positions(origin)
        self._index = -1
        self._pending = None
        context, plan = self._context, self._plan
        metadata = {
            "component": context.recipe.name,
            "recipe_hash": context.recipe.appearance_hash(),
            "crop": context.crop_parameters.as_dict(),
            "label_origin_mm": [float(v) / MM for v in origin],
            "direction": [float(v) for v in plan.direction],
            "cameras": {
                name: {"error_direction": g.error_direction.tolist(), "depth_m": g.depth_m, "focal_px": g.focal_px}
                for name, g in context.crops.items()
            },
        }

        def begin(backend: CellBackend) -> Any:
            tcp = backend.tcp_pose()
            rise = float((origin - tcp.position) @ plan.direction)
            backend.move_linear(tcp.with_position(tcp.position + plan.direction * rise), fine=True)  # out of the holes
            backend.move_linear(tcp.with_position(origin), fine=True)
            return context.dataset.begin(metadata)

        self.feedback_message = "lifting the part"
        self._future = self._worker.submit(begin) if self._worker is not None else None

    def _sample_job(self, index: int) -> Callable[[CellBackend], Any]:
        assert self._context is not None
        context, pending, position = self._context, self._pending, self._positions[index]
        origin, rotation = self._origin, self._plan.hover.rotation

        def sample(backend: CellBackend) -> None:
            backend.move_linear(Pose(position, rotation), fine=True)
            crops, meta = context.capture_crops(backend)
            offset = position - origin
            for name, crop in crops.items():
                geometry = context.crops[name]
                q = float((origin - position) @ geometry.error_direction)
                y = normalize(q, geometry.focal_px, geometry.size_px, geometry.depth_m)
                pending.add(index, name, crop, float(y), q / MM, offset / MM, meta[name])

        return sample

    def _finish_job(self) -> Callable[[CellBackend], Any]:
        pending, plan, origin = self._pending, self._plan, self._origin

        def finish(backend: CellBackend) -> tuple[bool, int]:
            start = Pose(origin, plan.hover.rotation)
            backend.move_linear(start, fine=True)
            attempt = plan.attempt_at(backend, start)
            pending.commit()
            return attempt.inserted, pending.insertion

        return finish

    def update(self) -> Status:
        result = self.poll_job()
        if result is PENDING:
            return Status.RUNNING
        if result is FAILED:
            if self._pending is not None:
                self._pending.discard()
            return Status.FAILURE
        if self._index == -1:
            self._pending = result
        elif self._index == len(self._positions):
            inserted, insertion = result
            assert self._context is not None
            count_key = keys.data_count_key(self._context.recipe.name)
            self.blackboard.set(count_key, len(self._context.dataset.insertion_ids()))
            self.blackboard.set(keys.COLLECTED, insertion)
            self._context.event("insertion_collected", insertion=insertion, crops=self._pending.count)
            if not inserted:
                self.fail(f"{self.name}: re-insertion at the label origin failed after collecting insertion {insertion}")
                return Status.FAILURE
            self.feedback_message = f"committed insertion {insertion} ({self._pending.count} crops), part re-inserted"
            return Status.SUCCESS
        self._index += 1
        if self._index < len(self._positions):
            self._future = self._worker.submit(self._sample_job(self._index))  # type: ignore[union-attr]
            self.feedback_message = f"sample {self._index + 1}/{len(self._positions)}"
        else:
            self._future = self._worker.submit(self._finish_job())  # type: ignore[union-attr]
            self.feedback_message = "re-inserting and committing"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        pending_future = self._future
        super().terminate(new_status)
        if new_status == Status.INVALID and self._pending is not None and self._worker is not None:
            pending, self._pending = self._pending, None
            if pending_future is not None:
                pending_future.add_done_callback(lambda _: pending.discard())
            else:
                pending.discard()
