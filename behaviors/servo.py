"""Visual servoing (paper, Algorithm 1): capture, predict y per camera, solve U e = q, move."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.base import FAILED, PENDING, BackendAction
from behaviors.context import ServoContext, context_from
from cell.backend import CellBackend
from cell.geometry import MM, Pose
from cell.plan import CyclePlan
from cell.servo_geometry import denormalize, solve_inplane_error


class VisualServo(BackendAction):
    """`n_iters` corrections from the current TCP; a correction that is, or would take the TCP,
    beyond the recipe's bound from where servoing started is refused (FAILURE), which hands over to
    spiral search from where the TCP is."""

    def __init__(self, name: str, plan: CyclePlan, n_iters: int, max_correction_mm: float) -> None:
        super().__init__(name)
        self._plan = plan
        self._n_iters = n_iters
        self._max_correction_m = max_correction_mm * MM
        self._context: ServoContext | None = None
        self._iteration = 0
        self._phase = "predict"
        self._records: list[dict[str, Any]] = []
        self._tcp: Pose | None = None
        self._start: Pose | None = None
        self.blackboard.register_key(keys.SEARCH_START, access=Access.WRITE)
        self.blackboard.register_key(keys.SERVO_ITERATIONS, access=Access.WRITE)
        self.blackboard.register_key(keys.SERVO_REFUSED, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        self._context = context_from(self.name, kwargs)

    def _predict_job(self) -> Callable[[CellBackend], Any]:
        context = self._context
        assert context is not None

        def predict(backend: CellBackend) -> tuple[Pose, np.ndarray, dict[str, float], float, float]:
            if context.model is None:
                raise RuntimeError("servoing is enabled but no model is loaded")
            tcp = backend.tcp_pose()
            capture_started = backend.now()
            crops, _ = context.capture_crops(backend)
            capture_s = backend.now() - capture_started
            started = time.perf_counter()
            names = list(crops)
            y = context.model.predict([crops[name] for name in names])
            q = [
                float(denormalize(float(y_j), context.crops[name].focal_px, context.crops[name].size_px, context.crops[name].depth_m))
                for name, y_j in zip(names, y, strict=True)
            ]
            correction = solve_inplane_error([context.crops[name].error_direction for name in names], q)
            compute_s = time.perf_counter() - started
            backend.account_compute(compute_s)
            return tcp, correction, {name: q_j / MM for name, q_j in zip(names, q, strict=True)}, capture_s, compute_s

        return predict

    def initialise(self) -> None:
        self._iteration, self._phase, self._records = 0, "predict", []
        self._start = None
        self.blackboard.set(keys.SERVO_REFUSED, False)
        self.feedback_message = "iteration 1: capturing"
        self._future = self._worker.submit(self._predict_job()) if self._worker is not None else None

    def update(self) -> Status:
        result = self.poll_job()  # a backend or model error fails the leaf: spiral search takes over
        if result is PENDING:
            return Status.RUNNING
        if result is FAILED:
            return Status.FAILURE
        if self._phase == "predict":
            tcp, correction, q_mm, capture_s, compute_s = result
            self._tcp = tcp
            magnitude = float(np.linalg.norm(correction))
            record = {
                "iteration": self._iteration + 1,
                "q_mm": {k: round(v, 5) for k, v in q_mm.items()},
                "correction_mm": [round(float(v) / MM, 5) for v in correction],
                "correction_norm_mm": round(magnitude / MM, 5),
                "capture_s": round(capture_s, 5),
                "inference_s": round(compute_s, 5),
            }
            if self._start is None:
                self._start = tcp
            total = float(np.linalg.norm(tcp.position + correction - self._start.position))
            if magnitude > self._max_correction_m or total > self._max_correction_m:
                record["refused"] = True
                self._records.append(record)
                self.blackboard.set(keys.SERVO_ITERATIONS, list(self._records))
                self.blackboard.set(keys.SERVO_REFUSED, True)
                self.blackboard.set(keys.SEARCH_START, tcp)
                self.fail(
                    f"refused a {magnitude / MM:.3f} mm correction ({total / MM:.3f} mm from the approach; bound "
                    f"{self._max_correction_m / MM:.3f} mm): spiral search from here"
                )
                return Status.FAILURE
            target = tcp.with_position(tcp.position + correction)
            record["tcp_after_mm"] = [round(float(v) / MM, 5) for v in target.position]
            self._records.append(record)
            self.blackboard.set(keys.SERVO_ITERATIONS, list(self._records))
            self._phase = "move"
            self._future = self._worker.submit(_timed_move(target))  # type: ignore[union-attr]
            self._tcp = target
            self.feedback_message = f"iteration {self._iteration + 1}: moving {magnitude / MM:.3f} mm"
            return Status.RUNNING
        self._records[-1]["move_s"] = round(float(result), 5)
        self.blackboard.set(keys.SERVO_ITERATIONS, list(self._records))
        self._iteration += 1
        if self._iteration >= self._n_iters:
            assert self._tcp is not None
            self.blackboard.set(keys.SEARCH_START, self._tcp)
            last = self._records[-1]["correction_norm_mm"]
            self.feedback_message = f"{self._n_iters} iterations, last correction {last:.4f} mm"
            return Status.SUCCESS
        self._phase = "predict"
        self._future = self._worker.submit(self._predict_job())  # type: ignore[union-attr]
        self.feedback_message = f"iteration {self._iteration + 1}: capturing"
        return Status.RUNNING


def _timed_move(target: Pose) -> Callable[[CellBackend], float]:
    def move(backend: CellBackend) -> float:
        started = backend.now()
        backend.move_linear(target, fine=True)
        return backend.now() - started

    return move
