"""The robustness sweep's worlds and report (scripts/benchmark_robustness.py), without running trials."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Any

from core.cell_config import load_cell_config
from sim.config import SimBackendConfig
from tests.conftest import load_script


def _sweep() -> ModuleType:
    return load_script("benchmark_robustness")


def _backend(sweep: ModuleType, factor: str, level: float) -> SimBackendConfig:
    cell_path = sweep.CELLS["paper"]
    world = sweep.world_cell(load_cell_config(cell_path), cell_path, factor, level)
    return SimBackendConfig.model_validate(world.backend, context={"base_dir": str(cell_path.parent)})


def test_every_world_but_the_optics_own_keeps_the_published_picture_the_models_learnt() -> None:
    sweep = _sweep()
    published = _backend(sweep, "all", 1.0)
    assert published.optics.board_print and published.optics.f_number is not None
    baseline, bent = _backend(sweep, "none", 0.0), _backend(sweep, "lead_tips", 3.0)
    assert baseline.optics == published.optics and bent.optics == published.optics
    assert baseline.uncertainty.lead_tip_std_mm != published.uncertainty.lead_tip_std_mm  # the other factors are ideal
    flat = _backend(sweep, "optics", 0.0)
    assert not flat.optics.board_print and flat.optics.f_number is None and not flat.optics.distorts
    doubled = _backend(sweep, "optics", 2.0)
    assert published.optics.f_number is not None and doubled.optics.f_number == published.optics.f_number / 2


def _record(index: int, success: bool, insertable: bool | None = True, reason: str | None = None,
            residual: float | None = None) -> dict[str, Any]:
    return {"index": index, "outcome": "inserted" if success else "rejected", "success": success, "part_insertable": insertable,
            "center_hit": success, "time_s": 0.4 if success else None, "attempts": 1, "residual_after_servo_mm": residual,
            "rejected_after_s": None if success else 8.0, "servo_used": True, "failure_reason": reason}


def test_the_report_names_each_good_part_lost_and_what_rejected_it_and_not_the_parts_that_could_not_go_in(tmp_path: Path) -> None:
    sweep = _sweep()
    budget = "no insertion within the servoed budget: 49 attempts within 0.247 mm of where servoing put the part"
    spiral = "spiral search exhausted: 1159 attempts within 1.5 mm, no insertion"
    looked = ("no insertion within the servoed budget (67 attempts) nor at 1 pin-to-pin shifts of the aim; servoing had gone "
              "beyond the labels' reach, but a look from 0.50 mm off the aim put the hole 0.031 mm from it, inside the budget")
    trials = {"led": [_record(0, True), _record(1, False, reason=budget, residual=0.19)],
              "c2": [_record(0, False, insertable=False, reason=budget, residual=0.03), _record(1, False, reason=spiral),
                     _record(2, False, reason=looked) | {"true_initial_error_mm": 1.83}]}
    lost = sweep.losses(trials)
    assert lost == ["LED trial 2 (the servoed budget, 0.19 mm off after servoing)", "C2 trial 2 (the whole spiral)",
                    "C2 trial 3 (the budget, the pin-to-pin shifts and a look at the aim, 1.83 mm off at the approach)"]
    row = {"world": "lead_tips x2", "factor": "lead_tips", "level": 2.0}
    for method in sweep.METHODS:
        row[method] = sweep.figures([record for records in trials.values() for record in records])
        row[f"{method}_lost"] = lost if method == "vs" else []
    results = {"commit": "abc1234", "seed": 0, "trials": 2, "cells": {"paper": "configs/cells/sim.yaml"}, "profiles": {"paper": [row]}}
    sweep.write_report(results, tmp_path, "python scripts/benchmark_robustness.py ...")
    report = (tmp_path / "robustness.md").read_text(encoding="utf-8")
    assert "- lead_tips x2, the cell's servoing: LED trial 2 (the servoed budget, 0.19 mm off after servoing); C2 trial 2" in report
    assert "the paper's Algorithm 1: LED" not in report
    assert "| lead_tips x2 | 1/4 | 1/5 |" in report  # inserted of the insertable, first point of all trials
