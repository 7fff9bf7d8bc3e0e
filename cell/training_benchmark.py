"""Benchmark (not a test): held-out accuracy against training time for the training options that
matter, on a component's own collected dataset, each measured against the simulator's truth where
the dataset carries it. Trains in this process, one option after another (never two at once)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cell.model_report import evaluate_checkpoint
from core.recipe import Recipe
from core.training import CHECKPOINT, train_config_for

# name -> changes to the recipe's training configuration
OPTIONS: dict[str, dict[str, Any]] = {
    "resnet18 128px 5ep": {"architecture": "resnet18", "max_epochs": 5},
    "resnet18 64px 8ep": {"architecture": "resnet18", "input_px": 64, "max_epochs": 8},
    "smallcnn 128px 14ep": {"architecture": "smallcnn", "max_epochs": 14},
    "smallcnn 64px 14ep": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14},
    "smallcnn 64px 6ep": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 6},
    "smallcnn 64px 14ep bs64": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "batch_size": 64},
    "smallcnn 64px 14ep 1 thread": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "threads": 1},
}


def benchmark_training(
    recipe: Recipe, component_dir: Path, names: list[str], report: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    from models.train import train

    rows = []
    for name in names:
        changes = dict(OPTIONS[name])
        threads = int(changes.pop("threads", 2))
        config = train_config_for(recipe).model_copy(update={**changes, "threads": threads, "max_minutes": 30.0, "patience": 100})
        out_dir = component_dir / "benchmarks" / "training" / name.replace(" ", "-")
        started = time.monotonic()
        metadata = train(component_dir / "dataset", out_dir, config)
        wall_s = time.monotonic() - started
        evaluated = evaluate_checkpoint(component_dir, out_dir / CHECKPOINT, recipe)
        row = {
            "option": name, **changes, "threads": threads, "epochs": metadata["epochs_run"], "train_s": round(wall_s, 1),
            "s_per_epoch": round(wall_s / max(metadata["epochs_run"], 1), 1),
            "val_rmse_vs_labels_mm": evaluated["val_rmse_vs_labels_mm"], "rmse_vs_truth_mm": evaluated["rmse_vs_truth_mm"],
            "train_crops": metadata["train_crops"],
        }
        rows.append(row)
        if report is not None:
            report(row)
    return rows
