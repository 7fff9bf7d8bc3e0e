"""Visual servoing (paper, Algorithm 1): capture, predict y per camera, solve U e = q, move."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import BackendAction, Job, Steps
from behaviors.context import ServoContext, context_from
from core.backend import CellBackend, MovesWhileCapturing
from core.geometry import MM, Pose
from core.plan import CyclePlan
from core.recipe import SpiralSearch as SpiralParameters
from core.servo_geometry import (
    denormalize,
    model_reach_mm,
    servoed_search_budget_mm,
    solve_inplane_error,
    stop_below_mm,
)
from core.servo_state import servoing_with_prior

TRACKING_RATIO = 0.5  # a correction after a move that keeps more than this of the one before: the model's gain is off by 2x or more, or its sign


def corrections_shrink(records: list[dict[str, Any]], noise_mm: float) -> bool:
    """Whether each correction, after the arm moved by the one before, is at most TRACKING_RATIO of it
    (pairs whose first is below `noise_mm` are noise). A model that sees the error it predicted
    (gain g: each correction (1 - g) times the last) leaves after a move what it missed of it."""
    norms = [float(r["correction_norm_mm"]) for r in records if "correction_norm_mm" in r]
    return all(after <= TRACKING_RATIO * before for before, after in zip(norms, norms[1:], strict=False) if before > noise_mm)


class VisualServo(BackendAction):
    """Up to `n_iters` corrections from the current TCP; a correction that is, or would take the TCP,
    beyond the recipe's bound from where servoing started is refused (FAILURE), which hands over to
    spiral search from where the TCP is. With `stop_sigmas`, servoing stops (SUCCESS, no move) at
    the first prediction small enough that, with `stop_sigmas` of the model's held-out error, the
    TCP is already inside the clearance radius."""

    default_phase = "servo"

    def __init__(
        self, name: str, plan: CyclePlan, n_iters: int, max_correction_mm: float,
        clearance_radius_mm: float | None = None, stop_sigmas: float | None = None,
        search: SpiralParameters | None = None,
    ) -> None:
        super().__init__(name)
        self._plan = plan
        self._n_iters = n_iters
        self._max_correction_m = max_correction_mm * MM
        self._clearance_radius_mm = clearance_radius_mm
        self._stop_sigmas = stop_sigmas
        self._search = search
        self._context: ServoContext | None = None
        self.blackboard.register_key(keys.SEARCH_START, access=Access.WRITE)
        self.blackboard.register_key(keys.SERVO_ITERATIONS, access=Access.WRITE)
        self.blackboard.register_key(keys.SERVO_REFUSED, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_BUDGET, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_FINE_RADIUS, access=Access.WRITE)
        self.blackboard.register_key(keys.SEARCH_FALLBACK_START, access=Access.WRITE)
        self.blackboard.register_key(keys.APPROACH_START, access=Access.READ)

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self._context = context_from(self.name, kwargs)

    def _predict_job(self, while_moving: bool = False, settle_to_mm: float | None = None) -> Job:
        assert self._context is not None
        return prediction_job(self._context, while_moving, settle_to_mm)

    def _hand_over_to_search(self, start: Pose, aimed: Pose, records: list[dict[str, Any]]) -> None:
        """Servoing succeeded: the spiral starts where it aimed, and need look only as far as the model's
        error reaches, first at half its tolerance near the aim. Where servoing went farther from the
        approach than the collection's labels reach, the model extrapolated and its held-out error does
        not bound it: if the budget finds nothing, the search tries the pin-to-pin shifts of the aim, looks at
        the aim from inside the labels' reach, and runs the whole spiral from the approach unless that look
        puts the hole within the budget of the aim."""
        assert self._context is not None
        if servoing_with_prior(self._context.state) and not corrections_shrink(records, self._tracking_noise_mm()):
            # A model that sees the error it corrected still there is not seeing this part: the search
            # starts where its guarantee holds, as after a refused correction.
            records[-1]["not_tracking"] = True
            self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
            self.blackboard.set(keys.SEARCH_START, self._approach(start))
            return
        self.blackboard.set(keys.SEARCH_START, aimed)
        val_rmse_mm, search = self._context.state.val_rmse_mm, self._search
        if search is None or val_rmse_mm is None:
            return
        moved_mm = float(np.linalg.norm(aimed.position - start.position)) / MM
        # The prior's error on this component is an estimate from others: no budget that would reject the
        # part, no finer first pass out to a multiple of it (its hundreds of attempts are what a wrong prior
        # costs); the spiral as from an approach.
        if search.servoed_budget_sigmas is None or servoing_with_prior(self._context.state):
            if moved_mm > search.tolerance_mm / 2:
                self.blackboard.set(keys.SEARCH_FALLBACK_START, self._approach(start))
            return
        budget_mm = servoed_search_budget_mm(val_rmse_mm, search.servoed_budget_sigmas, search.tolerance_mm)
        self.blackboard.set(keys.SEARCH_BUDGET, budget_mm * MM)
        if search.servoed_fine_sigmas is not None:
            self.blackboard.set(keys.SEARCH_FINE_RADIUS, model_reach_mm(val_rmse_mm, search.servoed_fine_sigmas) * MM)
        if moved_mm > self._context.recipe.collection.max_inplane_offset_mm:
            self.blackboard.set(keys.SEARCH_FALLBACK_START, self._approach(start))

    def _approach(self, measured: Pose) -> Pose:
        """Where a search "from the approach" starts: the approach as commanded, so that it is the very
        spiral a cycle without servoing runs (the pose measured at the first capture is off it by the
        arm's repeatability, which shifts the whole grid); `measured` where the tree gave none."""
        approach = self.blackboard.get(keys.APPROACH_START) if self.blackboard.exists(keys.APPROACH_START) else None
        return measured if approach is None else approach

    def _tracking_noise_mm(self) -> float:
        """Corrections below this (half the spiral's tolerance) are noise to `corrections_shrink`."""
        return (self._search.tolerance_mm if self._search is not None else 0.1) / 2

    def _stop_below_mm(self) -> float | None:
        assert self._context is not None
        val_rmse_mm = self._context.state.val_rmse_mm
        if self._stop_sigmas is None or self._clearance_radius_mm is None or val_rmse_mm is None:
            return None
        return stop_below_mm(self._clearance_radius_mm, val_rmse_mm, self._stop_sigmas)

    def steps(self) -> Steps:
        self.blackboard.set(keys.SERVO_REFUSED, False)
        records: list[dict[str, Any]] = []
        start: Pose | None = None
        target: Pose | None = None
        for iteration in range(1, self._n_iters + 1):
            self.feedback_message = f"iteration {iteration}: capturing"
            prediction: _Prediction = yield self._predict_job()
            tcp, correction = prediction.tcp, prediction.correction
            magnitude = float(np.linalg.norm(correction))
            record = prediction.record(iteration)
            start = tcp if start is None else start
            stop_mm = self._stop_below_mm()
            if stop_mm is not None and magnitude / MM <= stop_mm:
                record["stopped_below_mm"] = round(stop_mm, 5)
                records.append(record)
                self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
                self._hand_over_to_search(start, tcp, records)
                self.feedback_message = (f"stopped at iteration {iteration}: correction {magnitude / MM:.4f} mm "
                                         f"<= {stop_mm:.4f} mm, inside the clearance")
                return Status.SUCCESS
            total = float(np.linalg.norm(tcp.position + correction - start.position))
            if magnitude > self._max_correction_m or total > self._max_correction_m:
                record["refused"] = True
                records.append(record)
                self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
                self.blackboard.set(keys.SERVO_REFUSED, True)
                # Earlier corrections may have carried the arm off the approach; the search's guarantee
                # (a hole within its radius of the approach) holds only from the approach.
                self.blackboard.set(keys.SEARCH_START, self._approach(start))
                self.fail(
                    f"refused a {magnitude / MM:.3f} mm correction ({total / MM:.3f} mm from the approach; bound "
                    f"{self._max_correction_m / MM:.3f} mm): spiral search from the approach"
                )
                return Status.FAILURE
            target = tcp.with_position(tcp.position + correction)
            record["tcp_after_mm"] = [round(float(v) / MM, 5) for v in target.position]
            records.append(record)
            self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
            self.feedback_message = f"iteration {iteration}: moving {magnitude / MM:.3f} mm"
            move_s = yield _timed_move(target)
            record["move_s"] = round(float(move_s), 5)
            self.blackboard.set(keys.SERVO_ITERATIONS, list(records))
        assert target is not None
        assert start is not None
        self._hand_over_to_search(start, target, records)
        self.feedback_message = f"{self._n_iters} iterations, last correction {records[-1]['correction_norm_mm']:.4f} mm"
        return Status.SUCCESS


def prediction_job(context: ServoContext, while_moving: bool = False, settle_to_mm: float | None = None) -> Job:
    """Capture, predict and solve for the correction. At rest the correction is relative to the
    arm's reported pose; `while_moving`, relative to the reported pose at the middle of each
    camera's exposure (the first camera's pose is the reference: each camera's scalar is moved
    onto it along its own error direction)."""
    predictor, model = context.predictor, context.state.model

    def predict(backend: CellBackend) -> _Prediction:
        if predictor is None:
            raise RuntimeError("servoing is enabled but no model is loaded")
        tcp = None if while_moving else backend.tcp_pose()
        capture_started = backend.now()
        crops, frames, cut_s = context.capture_crops(backend, settle_to_mm)
        crop_files = None if context.crop_log is None else context.crop_log.save(context.recipe.name, crops)
        # waiting for the arm to come to rest before the first exposure is the move's, not the camera's
        settle_s = max(0.0, min(frame["timestamp_s"] for frame in frames.values()) - capture_started)
        capture_s = backend.now() - capture_started - cut_s - settle_s
        started = time.perf_counter()
        names = list(crops)
        y = predictor.predict([crops[name] for name in names])
        q = [
            float(denormalize(float(y_j), context.crops[name].focal_px, context.crops[name].size_px, context.crops[name].depth_m))
            for name, y_j in zip(names, y, strict=True)
        ]
        directions = [context.crops[name].error_direction for name in names]
        inference_s = time.perf_counter() - started
        exposed_at: dict[str, Pose] = {}
        if tcp is None:
            assert isinstance(backend, MovesWhileCapturing)
            exposed_at = {name: backend.tcp_pose_at(frames[name]["mid_exposure_s"]) for name in names}
            tcp = exposed_at[names[0]]
            q = [q_j + float(np.dot(u, exposed_at[name].position - tcp.position)) for name, q_j, u in zip(names, q, directions, strict=True)]
        started = time.perf_counter()
        correction = solve_inplane_error(directions, q)
        inference_s += time.perf_counter() - started
        backend.account_compute(inference_s)
        cameras = {
            name: {"exposed_s": round(frame["timestamp_s"] - capture_started, 6), "exposure_s": round(frame["exposure_s"], 6),
                   "received_s": None if frame["received_s"] is None else round(frame["received_s"] - capture_started, 6)}
            for name, frame in frames.items()
        }
        for name, pose in exposed_at.items():
            cameras[name]["tcp_at_exposure_mm"] = [round(float(v) / MM, 5) for v in pose.position]  # type: ignore[assignment]
        return _Prediction(tcp, correction, {name: q_j / MM for name, q_j in zip(names, q, strict=True)},
                           settle_s, capture_s, cut_s + inference_s, cameras, model, crop_files)

    return predict


@dataclass(frozen=True)
class _Prediction:
    tcp: Pose
    correction: np.ndarray
    q_mm: dict[str, float]
    settle_s: float
    capture_s: float
    compute_s: float
    cameras: dict[str, dict[str, Any]]
    model: str | None  # the model in use when this prediction was made (relative to the component)
    crop_files: dict[str, str] | None = None  # per camera, the crop it saw (relative to the run directory)

    def record(self, iteration: int, **fields: Any) -> dict[str, Any]:
        """The iteration's entry in `servo_iterations` (what both servo leaves record of a prediction)."""
        return {
            "iteration": iteration,
            **fields,
            "q_mm": {k: round(v, 5) for k, v in self.q_mm.items()},
            "correction_mm": [round(float(v) / MM, 5) for v in self.correction],
            "correction_norm_mm": round(float(np.linalg.norm(self.correction)) / MM, 5),
            "settle_s": round(self.settle_s, 5),
            "capture_s": round(self.capture_s, 5),
            "cameras": self.cameras,  # each camera's exposure start and frame in memory, from the capture's start, and its exposure time (0: not known)
            "inference_s": round(self.compute_s, 5),  # crops, forward pass and least squares
            "model": self.model,
            **({} if self.crop_files is None else {"crops": self.crop_files}),
        }


def _timed_move(target: Pose) -> Callable[[CellBackend], float]:
    def move(backend: CellBackend) -> float:
        started = backend.now()
        backend.move_linear(target, fine=True)
        return backend.now() - started

    return move
