"""The throughput benchmark's figures: the split is of servoed cycles that collected nothing."""

from __future__ import annotations

from typing import Any

import pytest

from benchmarks.throughput import ThroughputResult, component_figures, table


def cycle(success: bool = True, servoed: bool = True, collected: int | None = None, cycle_s: float = 5.0,
          insert_s: float = 0.2, center_hit: bool = True) -> dict[str, Any]:
    return {"success": success, "servo_used": servoed, "collected_insertion": collected, "cycle_time_s": cycle_s,
            "center_hit": center_hit, "phase_s": {"transit": 0.8, "insert": insert_s}}


def test_the_split_is_the_mean_of_the_servoed_cycles_that_collected_nothing() -> None:
    records = [cycle(cycle_s=5.0, insert_s=0.2), cycle(cycle_s=6.0, insert_s=0.4, center_hit=False),
               cycle(collected=3, cycle_s=30.0), cycle(servoed=False, cycle_s=40.0), cycle(success=False, cycle_s=9.0)]
    figures = component_figures("led", records)
    assert (figures.cycles, figures.inserted, figures.first_point, figures.servoed_steady) == (5, 4, 4, 2)
    assert figures.mean_cycle_s == pytest.approx(5.5)
    assert figures.phase_s["insert"] == pytest.approx(0.3) and figures.phase_s["return"] == 0.0


def test_the_table_has_a_row_per_component_and_the_board_per_component() -> None:
    result = ThroughputResult("configs/cells/sim.yaml", 2, 4, 25.0, 5.0, [component_figures("led", [cycle()])], 0)
    rows = table(result).splitlines()
    assert rows[2].startswith("| led | 1/1 | 1/1 | 1 |") and rows[2].endswith("| 5.00 |")
    assert rows[-1].startswith("| **board** (4 boards after 2)") and rows[-1].endswith("25.00 (5.00 a component) |")
