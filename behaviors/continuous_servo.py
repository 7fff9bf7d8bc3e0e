"""Continuous visual servoing: the arm does not stop to capture. The first capture is taken at rest
after the approach, once the tool's residual vibration is below the window the later captures are
taken in (a coarse first look: a later capture corrects what the vibration put in it); the move it
asks for starts at once, and every later capture is exposed while
the arm still moves, once it is within half the clearance radius of its target (an estimate from
where the arm started would only repeat the first one, and the model is most accurate near the
hole), its correction applied to the arm's pose at the middle of each camera's exposure (from the
backend's pose stream). The new estimate replaces the move in progress, which carries the arm's
motion on; a correction inside the stop rule ends servoing, and the arm finishes the move it is on."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors import keys
from behaviors.base import Steps
from behaviors.servo import VisualServo, _Prediction
from core.backend import CellBackend, MovesWhileCapturing
from core.errors import BackendError
from core.geometry import MM, Pose


def _moving_backend(backend: CellBackend) -> MovesWhileCapturing:
    if not isinstance(backend, MovesWhileCapturing):
        raise BackendError(f"servo.mode continuous: the {type(backend).__name__} cannot capture while the arm moves; "
                           "set servo.mode: stop_and_go in the recipe")
    return backend


def _start_move(target: Pose) -> Callable[[CellBackend], float]:
    def start(backend: CellBackend) -> float:
        moving = _moving_backend(backend)
        started = backend.now()
        moving.start_move_linear(target, fine=True)
        return backend.now() - started

    return start


def _arrive(backend: CellBackend) -> tuple[float, Pose]:
    started = backend.now()
    _moving_backend(backend).wait_for_motion()
    return backend.now() - started, backend.tcp_pose()


def _near_target(within_m: float) -> Callable[[CellBackend], float]:
    def approach(backend: CellBackend) -> float:
        started = backend.now()
        _moving_backend(backend).wait_for_motion(within_m)
        return backend.now() - started

    return approach


class ContinuousServo(VisualServo):
    """Up to `n_iters` captures, all but the first while moving; the same bound and stop rule as
    stop-and-go servoing (a correction beyond the bound is refused, and the arm is brought to rest
    where it is before spiral search starts from there)."""

    @property
    def _capture_within_m(self) -> float:
        return 0.5 * (self._clearance_radius_mm if self._clearance_radius_mm is not None else 0.1) * MM

    @property
    def _first_look_settle_mm(self) -> float:
        return self._capture_within_m / MM

    def steps(self) -> Steps:
        self.blackboard.set(keys.SERVO_REFUSED, False)
        records: list[dict[str, Any]] = []
        start: Pose | None = None
        commanded: Pose | None = None
        for iteration in range(1, self._n_iters + 1):
            approach_s = 0.0
            if commanded is not None:
                self.feedback_message = f"iteration {iteration}: waiting for the arm to near its target"
                approach_s = float((yield _near_target(self._capture_within_m)))
            moving = commanded is not None
            self.feedback_message = f"iteration {iteration}: capturing" + (" while moving" if moving else "")
            prediction: _Prediction = yield self._predict_job(while_moving=moving, settle_to_mm=None if moving else self._first_look_settle_mm)
            reference, correction = prediction.tcp, prediction.correction
            start = reference if start is None else start
            estimate = reference.position + correction
            magnitude = float(np.linalg.norm(correction))
            change = float(np.linalg.norm(estimate - (reference.position if commanded is None else commanded.position)))
            record = prediction.record(iteration, while_moving=commanded is not None, approach_s=round(approach_s, 5),
                                       target_change_mm=round(change / MM, 5))
            records.append(record)
            self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
            stop_mm = self._stop_below_mm()
            if stop_mm is not None and not moving:  # the first look may carry the vibration it tolerated
                stop_mm -= self._first_look_settle_mm
            if stop_mm is not None and magnitude / MM <= stop_mm:  # where the arm was exposed is inside the clearance
                record["stopped_below_mm"] = round(stop_mm, 5)
                if commanded is None:  # at rest, already inside the clearance: no move at all
                    self._hand_over_to_search(start, reference, records)
                    self.feedback_message = f"stopped at iteration 1: correction {magnitude / MM:.4f} mm <= {stop_mm:.4f} mm"
                    return Status.SUCCESS
                break
            total = float(np.linalg.norm(estimate - start.position))
            if magnitude > self._max_correction_m or total > self._max_correction_m:
                record["refused"] = True
                self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
                self.blackboard.set(keys.SERVO_REFUSED, True)
                arrive_s, _ = yield _arrive
                record["arrive_s"] = round(float(arrive_s), 5)
                self.blackboard.set(keys.SEARCH_START, self._approach(start))  # the search's guarantee holds from the approach
                self.fail(f"refused a correction to {total / MM:.3f} mm from the approach (bound "
                          f"{self._max_correction_m / MM:.3f} mm): spiral search from the approach")
                return Status.FAILURE
            commanded = start.with_position(estimate)
            record["tcp_after_mm"] = [round(float(v) / MM, 5) for v in commanded.position]
            self.feedback_message = f"iteration {iteration}: moving on to a target {change / MM:.3f} mm away"
            record["move_s"] = round(float((yield _start_move(commanded))), 5)
            self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
        assert commanded is not None
        arrive_s, _ = yield _arrive
        records[-1]["arrive_s"] = round(float(arrive_s), 5)
        self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
        assert start is not None
        self._hand_over_to_search(start, commanded, records)
        self.feedback_message = f"{len(records)} captures, the last {records[-1]['target_change_mm']:.4f} mm from the target"
        return Status.SUCCESS
