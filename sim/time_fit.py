"""Fit the simulated cell's latencies to what a run on a real cell recorded (`cell fit-time-model`).

Every servo iteration records, on the cell's own clock, how long its move took, how long the arm
was waited for before the first exposure, and when each camera's exposure started and its frame
was in memory. From those, with the motion limits and the cameras' windows of the cell config:

- command latency: a move's time less its trapezoidal profile and the configured settling; in
  continuous servoing, where a move is commanded without waiting for it, the command's own time;
- rest before an exposure: the wait before the first exposure, less the trigger latency, over the
  stop-and-go iterations that follow a servo move (the first follows the approach, whose end the
  records do not time: the force sensor's zeroing after it already counts towards the rest; a
  continuous servo's later captures do not wait for rest): from a run with none, the base's value
  is kept and named in `kept`;
- capture: `one_after_another` when each exposure waits for the last frame, else together; then the
  trigger: `hardware` when the exposures start at once, `software` when a trigger latency apart;
- exposure per camera: exposure start to frame in memory, less the window's readout and transfer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.cell_config import CellConfig
from core.errors import CellError
from core.geometry import MM
from sim.config import TimeModel
from sim.motion import trapezoid_time


@dataclass
class TimeFit:
    iterations: int
    camera_capture: str
    trigger: str
    command_latency_s: float
    capture_settle_s: float
    exposure_s: dict[str, float]
    residuals: dict[str, float] = field(default_factory=dict)  # rms of what the fitted model leaves unexplained, s
    kept: list[str] = field(default_factory=list)  # what the records could not tell: the base's values kept

    def as_profile(self, base: TimeModel, source: str) -> dict[str, Any]:
        cameras = {
            name: {**base.camera_timing(name).model_dump(), "exposure_s": round(exposure, 6)}
            for name, exposure in self.exposure_s.items()
        }
        return {
            "profile": f"fitted to {source}",
            "camera_capture": self.camera_capture,
            "backend": {"time_model": {
                "trigger": self.trigger,
                "command_latency_s": round(self.command_latency_s, 6),
                "settle_s": base.settle_s,
                "capture_settle_s": round(self.capture_settle_s, 6),
                "cameras": cameras,
            }},
        }


def servo_iterations(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [i for r in records for i in (r.get("servo_iterations") or []) if "move_s" in i and i.get("cameras")]


def fit_time_model(records: Sequence[dict[str, Any]], cell: CellConfig, base: TimeModel) -> TimeFit:
    iterations = servo_iterations(records)
    if not iterations:
        raise CellError("no servo iteration with its timings in these records: fit from a run that servoed")
    motion = cell.motion
    speed, accel = motion.fine_speed_mm_s * MM, motion.fine_acceleration_mm_s2 * MM
    overheads = np.array([
        float(i["move_s"]) if "while_moving" in i  # continuous: the move is commanded, not waited for
        else float(i["move_s"]) - trapezoid_time(float(i["correction_norm_mm"]) * MM, speed, accel) - base.settle_s
        for i in iterations
    ])
    first_trigger = [base.camera_timing(min(i["cameras"], key=lambda n: i["cameras"][n]["exposed_s"])).trigger_latency_s
                     for i in iterations]
    stop_and_go = [(i, t) for i, t in zip(iterations, first_trigger, strict=True) if "while_moving" not in i]
    after_a_move = [(i, t) for i, t in stop_and_go if int(i["iteration"]) > 1]
    rests = np.array([float(i["settle_s"]) - t for i, t in (after_a_move or stop_and_go)])
    kept = [] if len(rests) else ["capture_settle_s"]
    windows = {camera.name: camera.window_px for camera in cell.cameras}
    exposures: dict[str, list[float]] = {}
    starts_apart: list[float] = []
    for iteration in iterations:
        cameras = iteration["cameras"]
        for name, stamps in cameras.items():
            if stamps["received_s"] is None:
                raise CellError(f"camera {name}: the run did not record when its frames were in memory")
            timing, size = base.camera_timing(name), windows[name]
            readout_and_transfer = size * timing.line_time_s + size * size * timing.bytes_per_pixel / timing.link_bytes_per_s
            exposures.setdefault(name, []).append(float(stamps["received_s"]) - float(stamps["exposed_s"]) - readout_and_transfer)
        starts = sorted(float(s["exposed_s"]) for s in cameras.values())
        starts_apart.append(starts[-1] - starts[0])
    shortest = min(float(np.mean(v)) for v in exposures.values())
    apart = float(np.median(starts_apart))
    together = apart < 0.25 * shortest
    # a recording taken one camera after the other cannot tell what the trigger allows: keep the base's
    trigger = base.trigger if not together else ("hardware" if apart <= max(0.5 * min(first_trigger), 1e-5) else "software")
    return TimeFit(
        iterations=len(iterations), camera_capture="together" if together else "one_after_another", trigger=trigger,
        command_latency_s=max(0.0, float(overheads.mean())),
        capture_settle_s=max(0.0, float(rests.mean())) if len(rests) else base.capture_settle_s,
        exposure_s={name: max(0.0, float(np.mean(values))) for name, values in exposures.items()},
        residuals={"move_s": float(overheads.std()), **({"rest_s": float(rests.std())} if len(rests) else {}),
                   **{f"exposure_s[{name}]": float(np.std(values)) for name, values in exposures.items()}},
        kept=kept,
    )
