"""Collection in motion (`collection.mode: in_motion`): after a successful insertion the arm sweeps
without stopping along a smooth path through the samples' distribution (`SweepPath`), while the
cameras expose one frame after another. Each camera's crop is labelled from the arm's reported pose at the middle of its
exposure (the pose stream continuous servoing reads), not from where the arm was sent.

The sweep's speed keeps the blur inside `collection.max_blur_mm` (half that distance over the longest
exposure the first frame reports, taken at rest over the origin) and what not knowing the pose's
instant exactly puts into a label inside `collection.max_pose_error_mm` (that over the cell's
`motion.pose_clock_uncertainty_s`), at most the fine speed. A frame during which the tool moved further
than the blur limit is dropped. Cameras that report no exposure time, or a
backend that cannot capture while the arm moves, collect stop and go instead."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors import keys
from behaviors.base import Job, Steps
from behaviors.collect import CollectData
from core.backend import CellBackend, MovesWhileCapturing
from core.dataset import PendingInsertion
from core.geometry import MM, Pose, Vector

# the sweep blurs a frame by this share of the limit: the blur a frame is judged by comes from two reported poses,
# whose own noise (a UR's encoders: a few um) would otherwise drop good frames
BLUR_SHARE = 0.5
CATCH_UP = 1.1
LEAD_FRAMES = 2.0  # each frame, the arm is sent to where the path will be this many frames on: it never slows to arrive
# the path's angular rates, as multiples of its base rate: radius, bearing and height cycle at rates no two of which
# are in a small whole ratio, so the path does not retrace itself within an insertion
RADIAL, BEARING, HEIGHT = 1.0, 0.7, 1.3


@dataclass(frozen=True)
class SweepPath:
    """A rosette through the samples' distribution, smooth at every point: the in-plane offset's radius
    swings between 0 and R as (1 - cos) / 2 (more time near the centre and the rim, as the stop-and-go draw's
    uniform radius puts more samples per area near the centre), its bearing turns steadily, the height
    above contact swings between the draw's bounds, each from a phase drawn per insertion (a short sweep
    covers another part of the distribution each time); its top speed is `speed_m_s`, its accelerations a few
    hundredths of a g at a collection's speeds, far below the arm's lowest structural mode."""

    centre: Vector  # on the insertion axis at the lowest height
    basis: tuple[Vector, Vector]
    up: Vector
    radius_m: float
    low_m: float
    high_m: float
    speed_m_s: float
    phases: tuple[float, float, float]  # the radius's, the bearing's and the height's at the start

    @property
    def rate(self) -> float:
        half = (self.high_m - self.low_m) / 2
        peak = math.sqrt((RADIAL * self.radius_m / 2) ** 2 + (BEARING * self.radius_m) ** 2 + (HEIGHT * half) ** 2)
        return self.speed_m_s / max(peak, 1e-9)

    def speed_at(self, t_s: float) -> float:
        """The path's speed at `t_s` (at least a tenth of its top speed)."""
        step = 1e-3 / self.rate
        return max(float(np.linalg.norm(self.at(t_s + step) - self.at(t_s - step))) / (2 * step), 0.1 * self.speed_m_s)

    def at(self, t_s: float) -> Vector:
        k = self.rate
        radius = self.radius_m * (1 - math.cos(self.phases[0] + RADIAL * k * t_s)) / 2
        bearing = self.phases[1] + BEARING * k * t_s
        middle, half = (self.high_m + self.low_m) / 2, (self.high_m - self.low_m) / 2
        height = middle + half * math.sin(self.phases[2] + HEIGHT * k * t_s)
        a, b = self.basis
        return self.centre + radius * (math.cos(bearing) * a + math.sin(bearing) * b) + self.up * (height - self.low_m)


class CollectInMotion(CollectData):
    """As `CollectData`, the arm sweeping through the positions while the cameras expose."""

    def _label_frames(self, backend: MovesWhileCapturing, pending: PendingInsertion, index: int, origin: Vector,
                      crops: dict[str, np.ndarray], meta: dict[str, Any]) -> bool:
        """Label each camera's crop from the reported pose mid-exposure; False (nothing added) where the tool
        moved more than the blur limit during an exposure."""
        assert self._context is not None
        context = self._context
        limit_m = context.recipe.collection.max_blur_mm * MM
        labelled = []
        for name, crop in crops.items():
            frame = meta[name]
            start = backend.tcp_pose_at(frame["timestamp_s"]).position
            end = backend.tcp_pose_at(frame["timestamp_s"] + frame["exposure_s"]).position
            blur_m = float(np.linalg.norm(end - start))
            if blur_m > limit_m:
                return False
            position = backend.tcp_pose_at(frame["mid_exposure_s"]).position
            labelled.append((name, crop, position, {**frame, "blur_mm": round(blur_m / MM, 5), "labelled_from": "pose_at_exposure"}))
        for name, crop, position, capture in labelled:
            self._add(pending, index, name, crop, position, origin, capture)
        return True

    def _first_frame_job(self, pending: PendingInsertion, origin: Vector) -> Job:
        """At rest at the origin, a sample's height above contact: its frame, and the sweep's speed from the
        exposure it reports (None: the cameras report none, or the backend cannot capture while it moves),
        and whether the frame was kept."""
        assert self._context is not None
        context, rotation, plan = self._context, self._plan.hover.rotation, self._plan
        position = origin + plan.direction * plan.hover_clearance_m - plan.direction * 0.5 * context.recipe.collection.max_axial_offset_mm * MM

        def first(backend: CellBackend) -> tuple[float | None, bool]:
            backend.move_linear(Pose(position, rotation), fine=True)
            crops, meta, _ = context.capture_crops(backend)
            exposure_s = max(float(frame["exposure_s"]) for frame in meta.values())
            if not isinstance(backend, MovesWhileCapturing) or exposure_s <= 0:
                self._add_at_rest(backend, pending, 0, crops, meta, origin)
                return None, True
            kept = self._label_frames(backend, pending, 0, origin, crops, meta)
            collection = context.recipe.collection
            speed = BLUR_SHARE * collection.max_blur_mm * MM / exposure_s
            if self._plan.pose_time_uncertainty_s > 0:
                speed = min(speed, collection.max_pose_error_mm * MM / self._plan.pose_time_uncertainty_s)
            return speed, kept

        return first

    def _sweep_path(self, origin: Vector, speed_m_s: float) -> SweepPath:
        assert self._context is not None
        collection, plan = self._context.recipe.collection, self._plan
        rng = self._context.sample_rng
        contact_origin = origin + plan.direction * plan.hover_clearance_m
        low, high = 0.05 * MM, max(collection.max_axial_offset_mm, 0.1) * MM  # the stop-and-go draw's heights
        return SweepPath(contact_origin - plan.direction * low, plan.basis, -plan.direction, collection.max_inplane_offset_mm * MM,
                         low, high, speed_m_s, tuple(float(phase) for phase in rng.uniform(0, 2 * math.pi, 3)))  # type: ignore[arg-type]

    def _sweep_job(self, pending: PendingInsertion, index: int, path: SweepPath, started_s: float | None, origin: Vector,
                   period_s: float) -> Job:
        """One frame of the sweep: the arm sent on along the path, a frame exposed while it moves, labelled.
        Returns when the sweep started on the cell clock, whether the frame was kept, and how long it took."""
        assert self._context is not None
        context, rotation = self._context, self._plan.hover.rotation

        def sweep(backend: CellBackend) -> tuple[float, bool, float]:
            assert isinstance(backend, MovesWhileCapturing)
            begun = backend.now() if started_s is None else started_s
            ahead = backend.now() - begun + LEAD_FRAMES * period_s
            # a little faster than the path where the target is: the arm keeps up, and never arrives to stop
            backend.start_move_linear(Pose(path.at(ahead), rotation), fine=True, speed_m_s=CATCH_UP * path.speed_at(ahead))
            before = backend.now()
            crops, meta, _ = context.capture_crops(backend)
            kept = self._label_frames(backend, pending, index, origin, crops, meta)
            return begun, kept, backend.now() - before

        return sweep

    def steps(self) -> Steps:
        assert self._context is not None
        context = self._context
        wanted = context.recipe.collection.samples_per_insertion
        origin = np.asarray(self.blackboard.get(keys.LABEL_ORIGIN), dtype=float)
        self.feedback_message = "lifting the part"
        pending: PendingInsertion = yield self._begin_job(origin)
        dropped = 0
        speed_m_s: float | None = None
        try:
            speed_m_s, first_kept = yield self._first_frame_job(pending, origin)
            if speed_m_s is None:
                context.event("collection_stop_and_go", reason="the cameras report no exposure time or the backend cannot capture while it moves")
                for index, position in enumerate(self._sample_positions(origin)[1:wanted], start=1):
                    self.feedback_message = f"sample {index + 1}/{wanted} (stop and go: no exposure time to bound the blur)"
                    yield self._sample_job(pending, index, position, origin)
            else:
                path = self._sweep_path(origin, speed_m_s)
                taken, started_s, period_s = int(first_kept), None, 0.0
                while taken < wanted:
                    self.feedback_message = f"sweeping at up to {speed_m_s / MM:.2f} mm/s: frame {taken + 1}/{wanted}"
                    started_s, kept, period_s = yield self._sweep_job(pending, taken, path, started_s, origin, period_s)
                    taken, dropped = (taken + 1, dropped) if kept else (taken, dropped + 1)
                    if dropped > wanted:
                        pending.discard()
                        self.fail(f"{self.name}: {dropped} frames blurred beyond collection.max_blur_mm "
                                  f"({context.recipe.collection.max_blur_mm:g} mm) while sweeping at {speed_m_s / MM:.3f} mm/s")
                        return Status.FAILURE
            self.feedback_message = "re-inserting and committing"
            inserted: bool = yield self._finish_job(pending, origin)
        except BaseException:  # failed or preempted (GeneratorExit): nothing half-collected stays
            pending.discard()
            raise
        return self._committed(pending, inserted, in_motion=speed_m_s is not None,
                               sweep_speed_mm_s=None if speed_m_s is None else round(speed_m_s / MM, 4), frames_dropped=dropped)
