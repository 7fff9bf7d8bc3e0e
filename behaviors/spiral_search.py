"""Spiral search: one guarded insertion attempt per tick at isometric-grid points."""

from __future__ import annotations

import logging
from collections.abc import Generator
from typing import Any

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Job, Steps
from behaviors.context import ServoContext
from behaviors.servo import prediction_job
from core.backend import CellBackend, InsertionAttempt
from core.geometry import MM, Pose
from core.plan import CyclePlan
from core.recipe import SpiralSearch as SpiralParameters
from core.spiral import pin_alias_shifts, servoed_offsets, spiral_offsets

logger = logging.getLogger(__name__)


class SpiralSearch(BackendAction):
    """Attempts at start + offsets, nearest first; SUCCESS on insertion, FAILURE when exhausted. After
    servoing, the servo leaf may grant a budget (`SEARCH_BUDGET`): only the points that cover a success
    region centred within it are tried, and a part not found there is taken as one that cannot go in;
    and a fine radius (`SEARCH_FINE_RADIUS`) searched first at half the tolerance. Where servoing went
    beyond the labels' reach (`SEARCH_FALLBACK_START`), the budget's pattern is tried again at the aim
    shifted by each of the few pin-to-pin vectors (a row of like pins looks aligned one pitch off), then
    the whole spiral from the approach.

    What the pattern guarantees: a success region that contains a disc of diameter `tolerance_mm`
    centred within the search radius (or the budget) contains one of its points, whatever the region's
    shape: the bent leads' lens, the edge break's rounding; after servoing, one that contains a disc of
    half that centred within the fine radius too (`core.spiral.servoed_offsets`). A region thinner than
    that everywhere may be stepped over."""

    default_phase = "insert"

    def __init__(self, name: str, plan: CyclePlan, parameters: SpiralParameters) -> None:
        super().__init__(name)
        self._plan = plan
        self._offsets = spiral_offsets(parameters.tolerance_mm * MM, parameters.search_radius_mm * MM)
        self._radius_mm = parameters.search_radius_mm
        self._tolerance_m = parameters.tolerance_mm * MM
        self._context: ServoContext | None = None
        self.blackboard.register_key(keys.SEARCH_START, access=Access.READ)
        self.blackboard.register_key(keys.SEARCH_BUDGET, access=Access.READ)
        self.blackboard.register_key(keys.SEARCH_FINE_RADIUS, access=Access.READ)
        self.blackboard.register_key(keys.SEARCH_FALLBACK_START, access=Access.READ)
        self.blackboard.register_key(keys.SEARCH_AIM_CHECK, access=Access.WRITE)
        self.blackboard.register_key(keys.ATTEMPTS, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTED_AT, access=Access.WRITE)
        self.blackboard.register_key(keys.INSERTED_S, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_STARTED_S, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_ENDED_S, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        context = kwargs.get("servo")
        self._context = context if isinstance(context, ServoContext) else None

    @property
    def pattern_size(self) -> int:
        return len(self._offsets)

    def _point(self, offsets: np.ndarray, start: Pose, index: int) -> Pose:
        offset = offsets[index]
        shift = offset[0] * self._plan.basis[0] + offset[1] * self._plan.basis[1]
        return start.with_position(start.position + shift)

    def _attempt_job(self, point: Pose) -> Job:
        plan = self._plan

        def attempt(backend: CellBackend) -> tuple[InsertionAttempt, float, float]:
            started = backend.now()
            return plan.attempt_at(backend, point), started, backend.now()

        return attempt

    def _search(self, start: Pose, offsets: np.ndarray, first_index: int) -> Generator[Job, Any, bool]:
        """Attempts at start + each offset, counted on from `first_index`; True once one inserts."""
        total = first_index + len(offsets)
        for index in range(len(offsets)):
            count = first_index + index + 1
            self.feedback_message = f"attempt {count}/{total}"
            point = self._point(offsets, start, index)
            attempt, started_s, finished_s = yield self._attempt_job(point)
            if count == 1:
                self.blackboard.set(keys.SEARCH_STARTED_S, started_s)
            self.blackboard.set(keys.ATTEMPTS, count)
            self.blackboard.set(keys.SEARCH_ENDED_S, finished_s)
            if attempt.inserted:
                distance_mm = float(np.linalg.norm(point.position - start.position)) / MM
                self.blackboard.set(keys.INSERTED_AT, point.position)
                self.blackboard.set(keys.INSERTED_S, finished_s)
                self.feedback_message = f"inserted at attempt {count}, {distance_mm:.3f} mm from the start"
                return True
        return False

    def _look_at_aim(self, aim: Pose, approach: Pose, budget: float) -> Generator[Job, Any, dict[str, Any] | None]:
        """One capture at rest from half the labels' reach off `aim` towards `approach`: where the model
        then puts the hole, against the aim (None: no servoing context to look with)."""
        context = self._context
        if context is None or context.predictor is None:
            return None
        towards = approach.position - aim.position
        distance = float(np.linalg.norm(towards))
        if distance == 0.0:
            return None
        look_m = min(0.5 * context.recipe.collection.max_inplane_offset_mm * MM, distance)
        look = aim.with_position(aim.position + towards / distance * look_m)
        self.feedback_message = "looking at the aim from inside the labels' reach"
        yield lambda backend: backend.move_linear(look, fine=True)
        prediction = yield prediction_job(context)
        estimate = prediction.tcp.position + prediction.correction
        from_aim = float(np.linalg.norm(estimate - aim.position))
        ended = yield (lambda backend: backend.now())
        self.blackboard.set(keys.SEARCH_ENDED_S, ended)
        check = {
            "look_from_aim_mm": round(look_m / MM, 5),
            "estimate_from_aim_mm": round(from_aim / MM, 5),
            "budget_mm": round(budget / MM, 5),
            "aim_stands": from_aim <= budget,
            "correction_mm": [round(float(v) / MM, 5) for v in prediction.correction],
        }
        self.blackboard.set(keys.SEARCH_AIM_CHECK, check)
        logger.info("looked at the aim from %.2f mm off: the model puts the hole %.3f mm from it (budget %.3f mm)",
                    look_m / MM, from_aim / MM, budget / MM)
        return check

    def steps(self) -> Steps:
        start = self.blackboard.get(keys.SEARCH_START)
        start = start if start is not None else self._plan.hover
        budget, fine_radius = self.blackboard.get(keys.SEARCH_BUDGET), self.blackboard.get(keys.SEARCH_FINE_RADIUS)
        self.blackboard.set(keys.ATTEMPTS, 0)
        self.blackboard.set(keys.SEARCH_AIM_CHECK, None)
        if budget is None:
            if (yield from self._search(start, self._offsets, 0)):
                return Status.SUCCESS
            fallback = self.blackboard.get(keys.SEARCH_FALLBACK_START)
            if fallback is not None:  # servoing aimed off the approach: the guarantee holds from the approach
                if (yield from self._search(fallback, self._offsets, self.pattern_size)):
                    return Status.SUCCESS
                self.fail(f"spiral search exhausted: {self.pattern_size} attempts within {self._radius_mm} mm of where servoing "
                          f"aimed and as many of the approach, no insertion: the part cannot go in within {self._radius_mm} mm "
                          "of the approach (leads bent beyond the clearance, or the approach error beyond the search radius)")
                return Status.FAILURE
            self.fail(f"spiral search exhausted: {self.pattern_size} attempts within {self._radius_mm} mm, no insertion: the part "
                      f"cannot go in within {self._radius_mm} mm of the approach (leads bent beyond the clearance, or the "
                      "approach error beyond the search radius)")
            return Status.FAILURE
        budget = min(float(budget), self._radius_mm * MM)  # the covering ring of the budget's disc, a finer pattern within the fine radius first
        offsets = servoed_offsets(self._tolerance_m, 0.0 if fine_radius is None else min(float(fine_radius), budget), budget)
        if (yield from self._search(start, offsets, 0)):
            return Status.SUCCESS
        fallback = self.blackboard.get(keys.SEARCH_FALLBACK_START)
        if fallback is not None:
            # Beyond the labels' reach the model most often put each pin over its neighbour's hole: the
            # budget's pattern around the aim shifted by each pin-to-pin vector, then the whole spiral.
            tried = len(offsets)
            coarse = servoed_offsets(self._tolerance_m, 0.0, budget)
            aim = np.array([(start.position - fallback.position) @ axis for axis in self._plan.basis])
            aliases = pin_alias_shifts(np.asarray(self._plan.pin_offsets), self._radius_mm * MM, centre=aim)
            logger.info("no insertion within the servoed budget after servoing beyond the labels' reach: %d pin-to-pin "
                        "shifts of the aim, then the whole spiral from the approach", len(aliases))
            for shift in aliases:
                if (yield from self._search(start, coarse + shift, tried)):
                    return Status.SUCCESS
                tried += len(coarse)
            check = yield from self._look_at_aim(start, fallback, budget)
            if check is not None and check["aim_stands"]:
                self.fail(f"no insertion within the servoed budget ({len(offsets)} attempts) nor at {len(aliases)} pin-to-pin "
                          f"shifts of the aim; servoing had gone beyond the labels' reach, but a look from "
                          f"{check['look_from_aim_mm']:.2f} mm off the aim put the hole {check['estimate_from_aim_mm']:.3f} mm from "
                          "it, inside the budget: rejected as a part that cannot be inserted (leads bent beyond the clearance?)")
                return Status.FAILURE
            if (yield from self._search(fallback, self._offsets, tried)):
                return Status.SUCCESS
            self.fail(f"no insertion within the servoed budget ({len(offsets)} attempts), at {len(aliases)} pin-to-pin shifts "
                      f"of the aim nor in the whole spiral from the approach ({self.pattern_size} attempts within "
                      f"{self._radius_mm} mm): servoing had gone beyond the labels' reach")
            return Status.FAILURE
        self.fail(f"no insertion within the servoed budget: {len(offsets)} attempts within {budget / MM:.3f} mm of where "
                  "servoing put the part, which the model's error makes the whole of where it can go in: rejected as a "
                  "part that cannot be inserted (leads bent beyond the clearance?)")
        return Status.FAILURE
