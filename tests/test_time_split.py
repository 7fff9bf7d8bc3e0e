"""The cycle's time split drawn as a Gantt chart: rows per cycle or per board, bars from the row's start."""

from __future__ import annotations

from typing import Any

from cell.viewer.plots import GanttBar, gantt_rows, phases_plot


def span(phase: str, leaf: str, start_s: float, duration_s: float) -> dict[str, Any]:
    return {"phase": phase, "leaf": leaf, "start_s": start_s, "duration_s": duration_s}


def test_a_runs_cycles_are_one_row_each_measured_from_their_own_start() -> None:
    records = [
        {"index": 0, "phases": [span("grasp", "OpenGripper", 0.0, 0.3), span("insert", "SpiralSearch", 0.5, 2.0)]},
        {"index": 1, "phases": None},  # a record from before the split was recorded
        {"index": 2, "phases": [span("return", "MoveToFeeder", 10.0, 1.0), span("servo", "VisualServo", 12.0, 0.4)]},
    ]
    assert gantt_rows(records) == [
        ("cycle 0", [GanttBar("grasp", 0.0, 0.3), GanttBar("insert", 0.5, 2.0)]),
        ("cycle 2", [GanttBar("return", 0.0, 1.0), GanttBar("servo", 2.0, 0.4)]),
    ]


def test_a_board_is_one_row_of_its_components_cycles_one_after_the_other() -> None:
    records = [
        {"index": 3, "board": 3, "component": "ph", "phases": [span("return", "MoveToFeeder", 40.0, 1.0)]},
        {"index": 3, "board": 3, "component": "led", "phases": [span("return", "MoveToFeeder", 45.0, 1.5),
                                                                 span("insert", "SpiralSearch", 47.0, 0.2)]},
        {"index": 4, "board": 4, "component": "ph", "phases": [span("return", "MoveToFeeder", 50.0, 1.0)]},
    ]
    [(first, bars), (second, other)] = gantt_rows(records)
    assert (first, second) == ("board 3", "board 4")
    assert bars == [GanttBar("return", 0.0, 1.0, "ph"), GanttBar("return", 5.0, 1.5, "led"), GanttBar("insert", 7.0, 0.2, "led")]
    assert other == [GanttBar("return", 0.0, 1.0, "ph")]


def test_the_chart_names_the_phases_it_draws_and_says_when_there_is_nothing_to_draw() -> None:
    drawn = phases_plot([{"index": 0, "phases": [span("transit", "MoveAboveHole", 1.0, 0.8), span("release", "ReleasePart", 2.0, 0.3)]}])
    assert drawn.startswith(b"<?xml") and b"transit" in drawn and b"release" in drawn and b"reject" not in drawn
    assert b"no cycle with a time split yet" in phases_plot([{"index": 0, "phases": None}])
