"""The configuration cost read back from a run's events: cycles on the cell clock until the model
went final, and the trainings on the wall clock."""

from __future__ import annotations

from typing import Any

import pytest

from cell.running.configuration_cost import configuration_costs, cost_lines


def cycle(index: int, time_s: float, cycle_time_s: float, collected: int | None, servo: bool = False) -> dict[str, Any]:
    return {"event": "cycle_finished", "component": "led", "index": index, "time_s": time_s, "cycle_time_s": cycle_time_s,
            "collected_insertion": collected, "servo_used": servo, "wall_time": 0.0}


def events() -> list[dict[str, Any]]:
    return [
        cycle(0, 40.0, 80.0, 0), cycle(1, 40.0, 80.0, 1), cycle(2, 40.0, 80.0, 2),
        {"event": "training_started", "component": "led", "insertions": 3, "wall_time": 100.0},
        cycle(3, 40.0, 80.0, 3),
        {"event": "servo_provisional", "component": "led", "insertions": 3, "wall_time": 115.0},
        cycle(4, 5.0, 45.0, 4, servo=True),
        {"event": "training_started", "component": "led", "insertions": 5, "wall_time": 200.0},
        {"event": "servo_enabled", "component": "led", "insertions": 5, "wall_time": 230.0},
        cycle(5, 2.0, 4.0, None, servo=True),
        {"event": "training_started", "component": "c1", "insertions": 3, "wall_time": 300.0},
    ]


def test_cycles_until_the_final_models_data_and_every_training_before_it() -> None:
    cost = configuration_costs(events())["led"]
    assert cost["final"] and cost["cycles"] == 5 and cost["spiral_only_cycles"] == 4
    assert cost["cycles_cell_s"] == pytest.approx(4 * 80.0 + 45.0)
    assert cost["collection_cell_s"] == pytest.approx(4 * 40.0 + 40.0)
    assert cost["trainings"] == 2 and cost["training_wall_s"] == pytest.approx(15.0 + 30.0)
    assert cost["total_s"] == pytest.approx(365.0 + 45.0)
    assert cost["provisional_after_cycles"] == 4 and cost["final_after_cycles"] == 5


def test_a_training_still_running_at_the_end_is_not_counted_and_its_component_not_listed() -> None:
    assert "c1" not in configuration_costs(events())


def test_without_a_final_model_every_cycle_counts() -> None:
    cost = configuration_costs(events()[:7])["led"]
    assert not cost["final"] and cost["cycles"] == 5 and cost["trainings"] == 1
    line = cost_lines({"led": cost})[1]
    assert line.split()[-3:] == ["cycle", "4", "-"], "provisional after its fourth cycle, no final"


def test_a_provisional_model_confirmed_final_by_its_servoed_insertions_ends_the_configuration_there() -> None:
    confirmed = [*events()[:7], cycle(5, 2.0, 30.0, 5, servo=True),
                 {"event": "servo_confirmed", "component": "led", "insertions": 6, "wall_time": 260.0},
                 cycle(6, 2.0, 4.0, None, servo=True)]
    cost = configuration_costs(confirmed)["led"]
    assert cost["final"] and cost["final_after_cycles"] == 6 and cost["cycles"] == 6
    assert cost["trainings"] == 1 and cost["training_wall_s"] == pytest.approx(15.0), "the provisional model's training"
