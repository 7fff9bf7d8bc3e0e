"""Benchmark (not a test): held-out accuracy against training time for the training options that
matter, on a component's own collected dataset, each measured against the simulator's truth where
the dataset carries it. Trains in this process, one option after another (never two at once)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cell.running.model_report import evaluate_checkpoint
from core.recipe import Recipe
from core.training import CHECKPOINT, train_config_for
from core.workspace import DATASET_DIR

# name -> changes to the recipe's training configuration (each names its input size: a recipe's own
# `training.input_px` must not decide what an option measures)
OPTIONS: dict[str, dict[str, Any]] = {
    "resnet18 128px 5ep": {"architecture": "resnet18", "input_px": None, "max_epochs": 5},
    "resnet18 64px 8ep": {"architecture": "resnet18", "input_px": 64, "max_epochs": 8},
    "smallcnn 128px 14ep": {"architecture": "smallcnn", "input_px": None, "max_epochs": 14},
    "smallcnn 64px 14ep": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14},
    "smallcnn 64px 6ep": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 6},
    "smallcnn 64px 14ep bs64": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "batch_size": 64},
    "smallcnn 64px 14ep 1 thread": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "threads": 1},
    "smallcnn 64px 14ep, 30 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "samples": 30},
    "smallcnn 64px 14ep, 6 insertions": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 14, "insertions": 6},
    "smallcnn 64px 30ep": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30},
    "smallcnn 64px 30ep, 50 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30, "samples": 50},
    "smallcnn 64px 30ep, 60 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30, "samples": 60},
    "smallcnn 64px 30ep, 8 insertions": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30, "insertions": 8},
    "smallcnn 64px 30ep, 8 insertions, 60 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30, "insertions": 8, "samples": 60},
    "smallcnn 48px 30ep": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30},
    "smallcnn 48px 30ep, 3 insertions, 1 held out (the early model)": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30, "insertions": 3, "validation_insertions": 1},
    "smallcnn 48px 30ep, one network": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30, "ensemble_members": 1},
    "smallcnn 48px 30ep seed 1": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30, "seed": 1, "ensemble_members": 1},
    "smallcnn 48px 30ep, weight decay 0.05": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30, "weight_decay": 0.05, "ensemble_members": 1},
    "keypoints 48px 30ep": {"architecture": "keypoints", "input_px": 48, "max_epochs": 30, "ensemble_members": 1},
    "keypoints 64px 30ep": {"architecture": "keypoints", "input_px": 64, "max_epochs": 30, "ensemble_members": 1},
    "smallcnn 96px 30ep": {"architecture": "smallcnn", "input_px": 96, "max_epochs": 30},
    "smallcnn 128px 30ep": {"architecture": "smallcnn", "input_px": None, "max_epochs": 30},
    "smallcnn 64px 20ep lr 2e-3": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 20, "learning_rate": 2e-3},
    "smallcnn 64px 15ep from its own 3-insertion model": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 15, "continue_from_first": 3},
    "smallcnn 48px 15ep from its own 3-insertion model": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 15, "continue_from_first": 3},
    "smallcnn 48px 15ep from its own 3-insertion model, 80 samples/insertion": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 15, "continue_from_first": 3, "samples": 80},
    "smallcnn 48px 15ep from its own 3-insertion model, 90 samples/insertion": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 15, "continue_from_first": 3, "samples": 90},
    "smallcnn 48px 30ep from its own 3-insertion model": {"architecture": "smallcnn", "input_px": 48, "max_epochs": 30, "continue_from_first": 3},
    "smallcnn 64px 60ep, 50 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 60, "samples": 50},
    "smallcnn 64px 30ep bs16, 50 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 30, "batch_size": 16, "samples": 50},
    "smallcnn 64px 60ep, 8 insertions, 50 samples/insertion": {"architecture": "smallcnn", "input_px": 64, "max_epochs": 60, "insertions": 8, "samples": 50},
}


def _subset(component_dir: Path, insertions: int | None, samples: int | None) -> Path:
    """A view of the dataset with only its first `insertions` insertions and the first `samples`
    positions of each (both cameras), as if the cell had collected that much: labels rewritten,
    crops and the sim's truth linked."""
    import json

    source = component_dir / DATASET_DIR
    ids = sorted(int(p.name) for p in (source / "insertions").iterdir() if p.is_dir() and p.name.isdigit())
    view = component_dir / "benchmarks" / "training" / f"_data-i{insertions or 'all'}-s{samples or 'all'}"
    for insertion in ids[:insertions] if insertions else ids:
        name = f"{insertion:06d}"
        target = view / "insertions" / name
        target.mkdir(parents=True, exist_ok=True)
        labels = json.loads((source / "insertions" / name / "labels.json").read_text(encoding="utf-8"))
        if samples is not None:
            labels["samples"] = [entry for entry in labels["samples"] if int(entry["sample"]) < samples]
        (target / "labels.json").write_text(json.dumps(labels), encoding="utf-8")
        for item in (source / "insertions" / name).iterdir():
            link = target / item.name
            if item.name != "labels.json" and not link.exists():
                link.symlink_to(item.resolve())
    return view


def benchmark_training(
    recipe: Recipe, component_dir: Path, names: list[str], report: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    from models.train import train

    rows = []
    for name in names:
        changes = dict(OPTIONS[name])
        threads = int(changes.pop("threads", 2))
        insertions, samples = changes.pop("insertions", None), changes.pop("samples", None)
        first = changes.pop("continue_from_first", None)
        dataset_dir = _subset(component_dir, insertions, samples) if insertions or samples else component_dir / DATASET_DIR
        config = train_config_for(recipe).adjusted(**changes, threads=threads, max_minutes=30.0)
        out_dir = component_dir / "benchmarks" / "training" / name.replace(" ", "-")
        if first is not None:  # as the gate does: a first model on the first insertions, one held out; then continue from it
            early_dir = out_dir.with_name(out_dir.name + "-first")
            train(_subset(component_dir, first, samples), early_dir, train_config_for(recipe).adjusted(
                architecture=config.training.architecture, input_px=config.training.input_px, threads=threads, validation_insertions=1))
            config = config.adjusted(init_from=str(early_dir / CHECKPOINT))
        started = time.monotonic()
        metadata = train(dataset_dir, out_dir, config)
        wall_s = time.monotonic() - started
        evaluated = evaluate_checkpoint(component_dir, out_dir / CHECKPOINT, recipe)  # on the full held-out insertions
        row = {
            "option": name, **changes, "threads": threads, "insertions": insertions, "samples_per_insertion": samples, "epochs": metadata["epochs_run"], "train_s": round(wall_s, 1),
            "s_per_epoch": round(wall_s / max(metadata["epochs_run"], 1), 1),
            "val_rmse_vs_labels_mm": evaluated["val_rmse_vs_labels_mm"], "rmse_vs_truth_mm": evaluated["rmse_vs_truth_mm"],
            "rmse_vs_truth_within_0.3mm_mm": evaluated["rmse_vs_truth_within_0.3mm_mm"],
            "train_crops": metadata["train_crops"],
        }
        rows.append(row)
        if report is not None:
            report(row)
    return rows


def _merged(workspace_root: Path, others: list[Recipe], target: Recipe, view: Path) -> Path:
    """The other components' insertions as one dataset in the target's crop terms, every sample
    (`models.prior.merged_view`, rebuilt on every call)."""
    import shutil

    import numpy as np

    from core.dataset import CropParameters
    from models.prior import merged_view

    if view.exists():
        shutil.rmtree(view)
    merged_view({recipe.name: workspace_root / recipe.name / DATASET_DIR for recipe in others}, view,
                CropParameters.of(target), None, np.random.default_rng(0))
    return view


def benchmark_warm_start(
    recipe: Recipe, others: list[Recipe], workspace_root: Path, option: str, insertion_counts: list[int],
    report: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Train one model on the other components, then the held-out component on its first N
    insertions from scratch and from that model; accuracy against the truth on its held-out insertions."""
    from models.train import train

    component_dir = workspace_root / recipe.name
    changes = {k: v for k, v in OPTIONS[option].items() if k not in ("insertions", "samples", "threads")}
    base = train_config_for(recipe).adjusted(**changes, max_minutes=30.0, validation_insertions=2)
    root = component_dir / "benchmarks" / "warm-start"
    started = time.monotonic()
    shared = _merged(workspace_root, others, recipe, root / "_shared-data")
    shared_meta = train(shared, root / "shared", base)
    rows = [{"run": f"shared model on {', '.join(r.name for r in others)}", "train_s": round(time.monotonic() - started, 1),
             "epochs": shared_meta["epochs_run"], "rmse_vs_truth_mm": None}]
    if report is not None:
        report(rows[-1])
    for count in insertion_counts:
        data = _subset(component_dir, count, None)
        for start_from in (None, root / "shared" / CHECKPOINT):
            config = base.adjusted(init_from=None if start_from is None else str(start_from), validation_insertions=1)
            out_dir = root / f"n{count}-{'warm' if start_from else 'scratch'}"
            started = time.monotonic()
            metadata = train(data, out_dir, config)
            evaluated = evaluate_checkpoint(component_dir, out_dir / CHECKPOINT, recipe)
            rows.append({"run": f"{recipe.name}, {count} insertions, {'warm start' if start_from else 'from scratch'}",
                         "train_s": round(time.monotonic() - started, 1), "epochs": metadata["epochs_run"],
                         "rmse_vs_truth_mm": evaluated["rmse_vs_truth_mm"]})
            if report is not None:
                report(rows[-1])
    return rows
