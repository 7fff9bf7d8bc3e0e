"""What one cell cycle leaves in summary.json, and the aggregate over a run's cycles."""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors import keys
from core.geometry import MM, Pose, inplane_distance


@dataclass(frozen=True)
class TruthFigures:
    """The simulator's view of the cycle (None on a real cell)."""

    true_initial_error_mm: float | None = None
    residual_after_servo_mm: float | None = None
    part_insertable: bool | None = None  # could the part, as grasped, go in at all
    success_region: dict[str, float] | None = None  # its success region, seen from where the search started


@dataclass(frozen=True)
class CycleRecord:
    index: int
    success: bool
    outcome: str  # inserted | rejected | grasp_failed
    failure_reason: str | None  # the first cause
    failure_follow_ups: list[str]  # what the cause led to after it (commands refused while its fault was latched)
    time_s: float | None  # cell clock, TCP above the hole to inserted
    attempts: int
    servo_used: bool
    servo_refused: bool
    servo_iterations: list[dict[str, Any]]
    residual_after_servo_mm: float | None
    center_hit: bool
    retrospective_error_mm: float | None
    true_initial_error_mm: float | None
    part_insertable: bool | None  # simulator only: the part as grasped could go in somewhere
    truth_success_region: dict[str, float] | None  # simulator only: that region's width and length, and where the search started from it
    rejected_after_s: float | None  # cell clock, TCP above the hole to the search giving up
    approach_offset_mm: list[float]
    grasp_attempts: int
    collected_insertion: int | None
    cycle_time_s: float
    time_split_s: dict[str, float] | None
    frames: list[str] | None
    monitor: dict[str, Any] | None
    learning_failure: str | None  # a learning step failed after the insertion (which stands)
    probe_forces_n: list[float]  # each insertion attempt's peak force (a stub's, or what guiding the leads in took)
    probe_peak_force_n: float | None  # the highest of them
    search_aim_check: dict[str, Any] | None = None  # a fruitless servoed search beyond the labels' reach: the look that checked its aim
    phases: list[dict[str, Any]] | None = None  # every timed job of the cycle: phase, leaf, start (cell clock) and duration
    phase_s: dict[str, float] | None = None  # the cycle's time per phase (grasp, lift, transit, approach, servo, ...)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _round(value: float | None, digits: int = 5) -> float | None:
    return None if value is None else round(value, digits)


def cycle_record(
    index: int, status: Status, get: Callable[[str], Any], direction: np.ndarray, offset_m: np.ndarray,
    cycle_time_s: float, truth: TruthFigures, probe_forces_n: Sequence[float] = (),
) -> CycleRecord:
    """The record of a finished cycle from the blackboard (`get`) and the runner's own figures."""
    approach: Pose | None = get(keys.APPROACH_START)
    inserted_at = get(keys.INSERTED_AT)
    started_s, inserted_s = get(keys.INSERTION_STARTED_S), get(keys.INSERTED_S)
    success = status == Status.SUCCESS and inserted_at is not None
    attempts = int(get(keys.ATTEMPTS) or 0)
    iterations = get(keys.SERVO_ITERATIONS) or []
    phases = get(keys.PHASES)
    retrospective = inplane_distance(inserted_at - approach.position, direction) / MM if success and approach is not None else None
    return CycleRecord(
        index=index,
        success=success,
        outcome="inserted" if success else ("grasp_failed" if approach is None else "rejected"),
        failure_reason=None if success else get(keys.FAILURE_REASON),
        failure_follow_ups=[] if success else list(get(keys.FAILURE_FOLLOW_UPS) or []),
        time_s=round(inserted_s - started_s, 4) if success else None,
        attempts=attempts,
        servo_used=bool(iterations),
        servo_refused=bool(get(keys.SERVO_REFUSED)),
        servo_iterations=iterations,
        residual_after_servo_mm=_round(truth.residual_after_servo_mm),
        center_hit=success and attempts == 1,
        retrospective_error_mm=_round(retrospective),
        true_initial_error_mm=_round(truth.true_initial_error_mm),
        part_insertable=truth.part_insertable,
        truth_success_region=truth.success_region,
        rejected_after_s=(round(get(keys.SEARCH_ENDED_S) - started_s, 4)
                          if not success and started_s is not None and get(keys.SEARCH_ENDED_S) is not None else None),
        approach_offset_mm=[round(float(v) / MM, 5) for v in offset_m],
        grasp_attempts=int(get(keys.GRASP_ATTEMPTS) or 0),
        collected_insertion=get(keys.COLLECTED),
        cycle_time_s=round(cycle_time_s, 4),
        time_split_s=_time_split(success, started_s, get(keys.SEARCH_STARTED_S), inserted_s, iterations),
        frames=get(keys.FRAMES_SAVED),
        monitor=get(keys.MONITOR_VERDICT),
        learning_failure=get(keys.LEARNING_FAILURE),
        probe_forces_n=[round(float(f), 2) for f in probe_forces_n],
        probe_peak_force_n=round(float(max(probe_forces_n)), 2) if probe_forces_n else None,
        search_aim_check=get(keys.SEARCH_AIM_CHECK),
        phases=phases,
        phase_s=phase_totals(phases),
    )


def phase_totals(phases: list[dict[str, Any]] | None) -> dict[str, float] | None:
    """Seconds per phase, in the order the phases first ran."""
    if not phases:
        return None
    totals: dict[str, float] = {}
    for span in phases:
        totals[span["phase"]] = totals.get(span["phase"], 0.0) + float(span["duration_s"])
    return {phase: round(seconds, 4) for phase, seconds in totals.items()}


def _time_split(
    success: bool, started_s: float | None, search_started_s: float | None, inserted_s: float | None,
    iterations: list[dict[str, Any]],
) -> dict[str, float] | None:
    """Where an insertion's time went, on the cell clock: servo capture, inference (crops, forward
    pass, least squares) and motion (the moves and the wait for the arm to rest before an exposure;
    in continuous servoing, the commands and the wait for the arm to arrive after the last capture),
    then spiral search (its moves and probes); `other` is the rest (the controller's ticks between jobs)."""
    if not success or started_s is None or search_started_s is None or inserted_s is None:
        return None
    split = {
        "capture": sum(float(i.get("capture_s", 0.0)) for i in iterations),
        "inference": sum(float(i.get("inference_s", 0.0)) for i in iterations),
        "motion": sum(float(i.get("move_s", 0.0)) + float(i.get("settle_s", 0.0)) + float(i.get("arrive_s", 0.0))
                      + float(i.get("approach_s", 0.0)) for i in iterations),
        "spiral_search": inserted_s - search_started_s,
    }
    split["other"] = (inserted_s - started_s) - sum(split.values())
    return {name: round(value, 4) for name, value in split.items()}


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


class _Figures:
    """The figures over some cycle records, read one record at a time: counts, and one float per
    record for the means and the median (8 bytes each, not the record)."""

    def __init__(self) -> None:
        self.insertions = self.successes = self.center_hits = self.learning_failures = 0
        self.times, self.attempts, self.retrospective, self.true_initial = array("d"), array("d"), array("d"), array("d")

    def add(self, record: dict[str, Any]) -> None:
        self.insertions += 1
        self.center_hits += bool(record["center_hit"])
        self.learning_failures += bool(record.get("learning_failure"))
        if record["true_initial_error_mm"] is not None:
            self.true_initial.append(record["true_initial_error_mm"])
        if record["success"]:
            self.successes += 1
            self.times.append(record["time_s"])
            self.attempts.append(float(record["attempts"]))
            if record["retrospective_error_mm"] is not None:
                self.retrospective.append(record["retrospective_error_mm"])

    def result(self) -> dict[str, Any]:
        times = list(self.times)
        return {
            "insertions": self.insertions,
            "successes": self.successes,
            "failures": self.insertions - self.successes,
            "center_hits": self.center_hits,
            "learning_failures": self.learning_failures,
            "mean_time_s": _mean(times),
            "median_time_s": float(np.median(times)) if times else None,
            "max_time_s": max(times, default=None),
            "mean_attempts": _mean(list(self.attempts)),
            "mean_retrospective_error_mm": _mean(list(self.retrospective)),
            "mean_true_initial_error_mm": _mean(list(self.true_initial)),
        }


class RunningAggregate:
    """The figures over the cycle records added so far (and over the servoed and the unservoed
    ones), without holding them: a job of days keeps its records in its event log, not in memory."""

    def __init__(self) -> None:
        self._all, self._servoed, self._plain = _Figures(), _Figures(), _Figures()
        self._residuals = array("d")
        self._refused = 0

    def add(self, record: dict[str, Any]) -> None:
        self._all.add(record)
        if record.get("servo_used"):
            self._servoed.add(record)
            if record["residual_after_servo_mm"] is not None:
                self._residuals.append(record["residual_after_servo_mm"])
            self._refused += bool(record.get("servo_refused"))
        else:
            self._plain.add(record)

    def result(self) -> dict[str, Any]:
        result = self._all.result()
        if self._servoed.insertions:
            result["with_servo"] = {**self._servoed.result(), "mean_residual_after_servo_mm": _mean(list(self._residuals)),
                                    "refused": self._refused}
            result["without_servo"] = self._plain.result()
        return result


def aggregate(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures over a run's cycle records (`RunningAggregate`, all at once)."""
    running = RunningAggregate()
    for record in records:
        running.add(record)
    return running.result()
