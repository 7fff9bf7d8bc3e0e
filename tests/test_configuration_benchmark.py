"""The configuration benchmark's arithmetic: the median and the worst seed, a seed that never got there."""

from __future__ import annotations

from dataclasses import replace

from benchmarks.configuration import ConfigurationResult, _gap, table

BASE = ConfigurationResult("led", 1, 250.0, 60.0, 170.0, 0.03, 0.035, 0.033, 0.030, 1.8, 0.033, 0.030, 2, 10, 9, 10)


def test_the_table_gives_the_median_and_the_worst_seed_and_counts_those_that_never_got_there() -> None:
    results = [replace(BASE, configuration_s=300.0),
               replace(BASE, seed=2, final_s=200.0, final_truth_mm=0.040, follow_up_first_point=7, configuration_s=340.0),
               replace(BASE, seed=3, final_s=None, final_val_mm=None, final_truth_mm=None, final_gap=None, last_truth_mm=0.09,
                       last_val_mm=0.088, follow_up_first_point=None, follow_up_servoed=None, trainings=3)]
    row = table(results).splitlines()[2]
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[0] == "led" and cells[1] == "1, 2, 3"
    assert cells[3] == "185 / 200 (never in 1)", "median and worst of the seeds that got there, and how many did not"
    assert cells[4] == "0.0400 / 0.0900", "a seed without a final model counts with its last model"
    assert cells[7] == "0.80 / 0.70 (never in 1)", "the worst first-point rate is the lowest"
    assert cells[11] == "320 / 340 (never in 1)", "what configuring cost, where a final model came"


def test_the_gap_is_taken_at_the_epoch_each_network_kept() -> None:
    history = [
        {"member": 0, "train_rmse_y": 0.02, "val_rmse_y": 0.05}, {"member": 0, "train_rmse_y": 0.01, "val_rmse_y": 0.03},
        {"member": 1, "train_rmse_y": 0.01, "val_rmse_y": 0.02}, {"member": 1, "train_rmse_y": 0.005, "val_rmse_y": 0.04},
    ]
    best = {"history": history, "config": {"training": {"keep_epoch": "best"}}}
    assert _gap(best) == 2.5  # (0.03 / 0.01 + 0.02 / 0.01) / 2
    assert _gap({**best, "config": {"training": {"keep_epoch": "last"}}}) == 5.5  # (0.03 / 0.01 + 0.04 / 0.005) / 2
