"""Self-supervised data collection after a successful insertion (paper, Sec. III-C)."""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Job, Steps
from behaviors.context import LearningLeaf, ServoContext, context_from
from core.backend import CellBackend
from core.dataset import PendingInsertion
from core.geometry import MM, Pose, Vector
from core.plan import CyclePlan
from core.servo_geometry import normalize


class NeedsData(LearningLeaf):
    """SUCCESS while the component has fewer committed insertions than it needs."""

    def update(self) -> Status:
        context = self.context
        self.feedback_message = f"{context.collected}/{context.required} insertions collected"
        return Status.SUCCESS if context.needs_data else Status.FAILURE


@dataclass(frozen=True)
class Probe:
    """One refinement probe: whether the part went in, and where the arm said it was when it tried."""

    inserted: bool
    reported: Vector


class RefineCenter(BackendAction):
    """Find the success region's centre by chords: the chord along a through the success point, then
    the chord along b through that chord's midpoint, then along a again through the new midpoint
    (bisection on each side); label from the last midpoint.

    A spiral success lies anywhere in the region, mostly at its edge nearest the start. For a region
    symmetric about its centre (a disc, or the lens two bent leads leave), each chord's midpoint lies
    on that direction's line of midpoints through the centre, so alternating chords close in on it,
    and the last midpoint lies inside the region with room on both sides of its chord. The first chord
    only has to bring the second near the centre, and the third measures its direction again, so its
    edges are placed coarsely (`first_steps` bisections, the others' `steps`). Each side is
    searched out to the insertion tolerance, and further (doubling, twice) where the region reaches
    beyond it (a lead's edge break guides it in from further out).

    The bisection chooses where to send the arm; each edge is then placed between the farthest probe
    that went in and the nearest that did not, by where the arm reported itself at each: a move ends
    off where it was sent by the arm's repeatability, which its encoders see."""

    CHORDS = 3
    GROWTHS = 2

    default_phase = "collect"

    def __init__(
        self, name: str, plan: CyclePlan, tolerance_mm: float, steps: int, enabled: bool = True, first_steps: int = 1
    ) -> None:
        super().__init__(name)
        self._plan = plan
        self._reach = tolerance_mm * MM
        self._bisections = (first_steps,) + (steps,) * (self.CHORDS - 1)
        self._probes = 0
        self._enabled = enabled
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.READ)
        self.blackboard.register_key(keys.LABEL_ORIGIN, access=Access.WRITE)

    def _probe(self, origin: Vector, chord: int, direction: Vector, distance: float) -> Job:
        point = Pose(origin + direction * distance, self._plan.hover.rotation)
        plan = self._plan
        self.feedback_message = f"chord {chord + 1}/{self.CHORDS}: probing at {distance / MM:.4f} mm"

        def job(backend: CellBackend) -> Probe:
            attempt = plan.attempt_at(backend, point)
            return Probe(attempt.inserted, np.asarray(backend.tcp_pose().position, dtype=float))

        return job

    def _extent(self, origin: Vector, chord: int, direction: Vector) -> Generator[Job, Any, float]:
        """How far the region reaches from `origin` along `direction` (to within reach / 2^steps): bisection
        between the origin and the insertion tolerance, and only where every probe went in, a probe at the
        tolerance and beyond (doubling, twice)."""
        inside: list[float] = []
        outside: list[float] = []

        def probe_at(distance: float) -> Generator[Job, Any, bool]:
            probe: Probe = yield self._probe(origin, chord, direction, distance)
            self._probes += 1
            (inside if probe.inserted else outside).append(float((probe.reported - origin) @ direction))
            return probe.inserted

        bisections = self._bisections[chord]

        def bisect(lo: float, hi: float) -> Generator[Job, Any, None]:
            for _ in range(bisections):
                middle = (lo + hi) / 2
                lo, hi = (middle, hi) if (yield from probe_at(middle)) else (lo, middle)

        hi = self._reach
        yield from bisect(0.0, hi)
        for _ in range(self.GROWTHS + 1):
            if outside or not (yield from probe_at(hi)):
                break
            yield from bisect(hi, 2 * hi)
            hi *= 2
        if not outside:
            return max(inside)
        return (max(inside, default=0.0) + min(outside)) / 2

    def steps(self) -> Steps:
        inserted_at = self.blackboard.get(keys.INSERTED_AT)
        origin = None if inserted_at is None else np.asarray(inserted_at, dtype=float)
        if origin is None or not np.all(np.isfinite(origin)):
            self.fail(f"{self.name}: no successful insertion to refine")
            return Status.FAILURE
        if not self._enabled:
            self.blackboard.set(keys.LABEL_ORIGIN, origin)
            self.feedback_message = "refinement off: labels from the spiral's success point"
            return Status.SUCCESS
        a, b = self._plan.basis
        centre, widths = origin, []
        self._probes = 0
        for chord in range(self.CHORDS):
            axis = a if chord % 2 == 0 else b
            forward = yield from self._extent(centre, chord, axis)
            backward = yield from self._extent(centre, chord, -axis)
            centre = centre + axis * (forward - backward) / 2
            widths.append(forward + backward)
        self.blackboard.set(keys.LABEL_ORIGIN, centre)
        shift_mm = float(np.linalg.norm(centre - origin)) / MM
        self.feedback_message = (
            f"centre {shift_mm:.4f} mm from the success point after {self._probes} probes (chords "
            + ", ".join(f"{w / MM:.3f}" for w in widths) + " mm)"
        )
        return Status.SUCCESS


def nearest_neighbour_order(start: Vector, positions: list[Vector]) -> list[Vector]:
    """The same positions, each next one the nearest not yet visited: every move costs an
    acceleration and a deceleration, and short moves cost less (the labels do not depend on order)."""
    remaining = list(positions)
    ordered: list[Vector] = []
    here = start
    while remaining:
        nearest = int(np.argmin([np.linalg.norm(p - here) for p in remaining]))
        here = remaining.pop(nearest)
        ordered.append(here)
    return ordered


class CollectData(BackendAction):
    """Visit sampled TCP positions around the label origin, capture and label every camera (for where the
    arm reports itself at rest, which its repeatability puts off where it was sent), re-insert, then
    commit the insertion to the dataset in one atomic step. One sample per job; a failed or preempted
    collection leaves nothing of itself in the dataset."""

    default_phase = "collect"

    def __init__(self, name: str, plan: CyclePlan) -> None:
        super().__init__(name)
        self._plan = plan
        self._context: ServoContext | None = None
        self.blackboard.register_key(keys.LABEL_ORIGIN, access=Access.READ)
        self.blackboard.register_key(keys.COLLECTED, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self._context = context_from(self.name, kwargs)

    def _sample_positions(self, origin: Vector) -> list[Vector]:
        return nearest_neighbour_order(origin, self._drawn_positions(origin))

    def _drawn_positions(self, origin: Vector) -> list[Vector]:
        """`samples_per_insertion` TCP positions drawn around the label origin, in the order drawn."""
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

    def _metadata(self, origin: Vector) -> dict[str, Any]:
        assert self._context is not None
        context = self._context
        return {
            "component": context.recipe.name,
            "recipe_hash": context.recipe.appearance_hash(),
            "crop": context.crop_parameters.as_dict(),
            "label_origin_mm": [float(v) / MM for v in origin],
            "direction": [float(v) for v in self._plan.direction],
            "cameras": {
                name: {"error_direction": g.error_direction.tolist(), "depth_m": g.depth_m, "focal_px": g.focal_px}
                for name, g in context.crops.items()
            },
        }

    def _begin_job(self, origin: Vector) -> Job:
        assert self._context is not None
        dataset, plan, metadata = self._context.dataset, self._plan, self._metadata(origin)

        def begin(backend: CellBackend) -> PendingInsertion:
            tcp = backend.tcp_pose()
            rise = float((origin - tcp.position) @ plan.direction)
            backend.move_linear(tcp.with_position(tcp.position + plan.direction * rise), fine=True)  # out of the holes
            backend.move_linear(tcp.with_position(origin), fine=True)
            return dataset.begin(metadata)

        return begin

    def _sample_job(self, pending: PendingInsertion, index: int, position: Vector, origin: Vector) -> Job:
        assert self._context is not None
        context, rotation = self._context, self._plan.hover.rotation

        def sample(backend: CellBackend) -> None:
            backend.move_linear(Pose(position, rotation), fine=True)
            crops, meta, _ = context.capture_crops(backend)
            self._add_at_rest(backend, pending, index, crops, meta, origin)

        return sample

    def _add_at_rest(self, backend: CellBackend, pending: PendingInsertion, index: int, crops: dict[str, NDArray[np.uint8]],
                     meta: dict[str, Any], origin: Vector) -> None:
        """A sample's crops, captured at rest, labelled for where the move ended as the encoders see it."""
        at_rest = np.asarray(backend.tcp_pose().position, dtype=float)
        for name, crop in crops.items():
            self._add(pending, index, name, crop, at_rest, origin, {**meta[name], "labelled_from": "pose_at_rest"})

    def _add(self, pending: PendingInsertion, index: int, camera: str, crop: NDArray[np.uint8], position: Vector, origin: Vector,
             capture: dict[str, Any]) -> None:
        """One camera's crop of a sample, labelled for the TCP at `position` against the label origin."""
        assert self._context is not None
        geometry = self._context.crops[camera]
        q = float((origin - position) @ geometry.error_direction)
        y = normalize(q, geometry.focal_px, geometry.size_px, geometry.depth_m)
        pending.add(index, camera, crop, float(y), q / MM, (position - origin) / MM, capture)

    def _committed(self, pending: PendingInsertion, inserted: bool, **event: Any) -> Status:
        """The insertion is in the dataset: noted, and the cycle told whether the part went back in."""
        assert self._context is not None
        self.blackboard.set(keys.COLLECTED, pending.insertion)
        self._context.event("insertion_collected", insertion=pending.insertion, crops=pending.count, **event)
        if not inserted:
            self.fail(f"{self.name}: re-insertion at the label origin failed after collecting insertion {pending.insertion}")
            return Status.FAILURE
        self.feedback_message = f"committed insertion {pending.insertion} ({pending.count} crops), part re-inserted"
        return Status.SUCCESS

    def _finish_job(self, pending: PendingInsertion, origin: Vector) -> Job:
        plan = self._plan

        def finish(backend: CellBackend) -> bool:
            start = Pose(origin, plan.hover.rotation)
            backend.move_linear(start, fine=True)
            attempt = plan.attempt_at(backend, start)
            pending.commit()
            return attempt.inserted

        return finish

    def steps(self) -> Steps:
        origin = np.asarray(self.blackboard.get(keys.LABEL_ORIGIN), dtype=float)
        positions = self._sample_positions(origin)
        self.feedback_message = "lifting the part"
        pending: PendingInsertion = yield self._begin_job(origin)
        try:
            for index, position in enumerate(positions):
                self.feedback_message = f"sample {index + 1}/{len(positions)}"
                yield self._sample_job(pending, index, position, origin)
            self.feedback_message = "re-inserting and committing"
            inserted: bool = yield self._finish_job(pending, origin)
        except BaseException:  # failed or preempted (GeneratorExit): nothing half-collected stays
            pending.discard()
            raise
        return self._committed(pending, inserted)
