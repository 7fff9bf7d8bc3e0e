"""A job's aggregate is kept as it goes, without the records: the same figures as over the records."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from cell.running.records import RunningAggregate, aggregate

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


@settings(max_examples=60, deadline=None)
@given(st.lists(cycle_records(), max_size=40))
def test_the_running_aggregate_says_what_the_aggregate_over_the_records_says(records: list[dict[str, Any]]) -> None:
    running = RunningAggregate()
    for record in records:
        running.add(record)
    assert running.result() == aggregate(records)
