"""A job's aggregates are kept as it goes, without the records: the same figures as over the records."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cell.running.board_records import RunningBoardAggregate
from cell.running.records import RunningAggregate

_times = st.floats(0.05, 60.0, allow_nan=False)
_errors = st.floats(0.0, 3.0, allow_nan=False)


@st.composite
def cycle_records(draw: st.DrawFn) -> dict[str, Any]:
    success = draw(st.booleans())
    servoed = draw(st.booleans())
    return {
        "success": success, "center_hit": success and draw(st.booleans()), "servo_used": servoed,
        "servo_refused": servoed and draw(st.booleans()), "learning_failure": draw(st.sampled_from([None, "", "training failed"])),
        "time_s": draw(_times) if success else None, "attempts": draw(st.integers(1, 500)),
        "retrospective_error_mm": draw(_errors) if success else None,
        "true_initial_error_mm": draw(st.one_of(st.none(), _errors)),
        "residual_after_servo_mm": draw(st.one_of(st.none(), _errors)) if servoed else None,
    }


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    successes = [r for r in records if r["success"]]
    return {
        "insertions": len(records), "successes": len(successes), "failures": len(records) - len(successes),
        "center_hits": sum(1 for r in records if r["center_hit"]),
        "learning_failures": sum(1 for r in records if r.get("learning_failure")),
        "mean_time_s": _mean([r["time_s"] for r in successes]),
        "median_time_s": float(np.median([r["time_s"] for r in successes])) if successes else None,
        "max_time_s": max((r["time_s"] for r in successes), default=None),
        "mean_attempts": _mean([float(r["attempts"]) for r in successes]),
        "mean_retrospective_error_mm": _mean([r["retrospective_error_mm"] for r in successes]),
        "mean_true_initial_error_mm": _mean([r["true_initial_error_mm"] for r in records if r["true_initial_error_mm"] is not None]),
    }


def aggregate(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures as the whole list of records gives them (the definition the running one keeps)."""
    result = _figures(records)
    servoed = [r for r in records if r.get("servo_used")]
    if servoed:
        result["with_servo"] = {
            **_figures(servoed),
            "mean_residual_after_servo_mm": _mean([r["residual_after_servo_mm"] for r in servoed if r["residual_after_servo_mm"] is not None]),
            "refused": sum(1 for r in servoed if r.get("servo_refused")),
        }
        result["without_servo"] = _figures([r for r in records if not r.get("servo_used")])
    return result


@settings(max_examples=60, deadline=None)
@given(st.lists(cycle_records(), max_size=40))
def test_the_running_aggregate_says_what_the_aggregate_over_the_records_says(records: list[dict[str, Any]]) -> None:
    running = RunningAggregate()
    for record in records:
        running.add(record)
    assert running.result() == aggregate(records)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(1.0, 200.0, allow_nan=False), st.booleans(), st.integers(0, 3), st.integers(0, 5)), max_size=30))
def test_the_boards_running_aggregate_compares_the_first_and_last_five_boards(boards: list[tuple[float, bool, int, int]]) -> None:
    running = RunningBoardAggregate()
    for index, (time_s, complete, rejects, servoed) in enumerate(boards):
        running.add({"board": index, "time_s": time_s, "complete": complete, "rejects": rejects, "servoed": ["c"] * servoed})
    result, times = running.result(), [b[0] for b in boards]
    n = min(5, len(boards))
    assert result["boards"] == len(running) == len(boards) and result["compared_boards"] == n
    assert result["complete_boards"] == sum(b[1] for b in boards) and result["rejects"] == sum(b[2] for b in boards)
    assert result["servoed_per_board"] == [b[3] for b in boards]
    if boards:
        assert result["mean_board_time_s"] == round(float(np.mean(times)), 3)
        assert result["first_boards_mean_time_s"] == round(float(np.mean(times[:n])), 3)
        assert result["last_boards_mean_time_s"] == round(float(np.mean(times[-n:])), 3)
    else:
        assert result["mean_board_time_s"] is None and result["last_boards_mean_time_s"] is None
