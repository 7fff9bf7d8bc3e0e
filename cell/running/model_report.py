"""Model accuracy on held-out insertions: against the self-supervised labels (what a real cell can
know) and, where the simulator left its truth beside the labels, against the true hole centre."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.dataset import CropParameters, Dataset, DatasetError
from core.recipe import Recipe
from core.workspace import DATASET_DIR
from models.data import load_tensors
from models.loading import load_for_recipe


def _rmse(values: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values else None


def evaluate_checkpoint(component_dir: Path, checkpoint: Path, recipe: Recipe, insertions: Sequence[int] | None = None) -> dict[str, Any]:
    """On the model's held-out insertions, or on `insertions` (say, the ones collected after it trained)."""
    crop = CropParameters.of(recipe)
    model = load_for_recipe(checkpoint, recipe)
    dataset = Dataset(component_dir / DATASET_DIR)
    held_out = [int(i) for i in model.metadata["validation_insertions"]] if insertions is None else [int(i) for i in insertions]
    samples = [s for s in dataset.samples(crop) if s.insertion in held_out]
    if not samples:
        which = "the model's validation insertions" if insertions is None else "insertions"
        raise DatasetError(f"{dataset.root}: {which} {held_out} are not in the dataset")
    tensors = load_tensors(dataset, samples, crop)
    predictions: list[float] = []
    for start in range(0, len(samples), 64):
        predictions.extend(model.predict(list(tensors.images[start : start + 64].numpy())).tolist())
    truth: dict[tuple[int, int, str], float] = {}
    origin_errors = []
    for insertion in held_out:
        path = dataset.insertions_dir / f"{insertion:06d}" / "truth.json"
        if path.is_file():
            data = json.loads(path.read_text(encoding="utf-8"))
            origin_errors.append(float(data["label_origin_error_mm"]))
            for entry in data["samples"]:
                truth[(insertion, int(entry["sample"]), str(entry["camera"]))] = float(entry["q_true_mm"])
    labels = {i: dataset.labels(i) for i in held_out}
    vs_label, vs_truth, label_noise, near = [], [], [], []
    for sample, y_pred in zip(samples, predictions, strict=True):
        camera = labels[sample.insertion]["cameras"][sample.camera]
        q_pred = y_pred * crop.size_px * camera["depth_m"] / camera["focal_px"] * 1e3
        vs_label.append(q_pred - sample.q_mm)
        key = (sample.insertion, sample.sample, sample.camera)
        if key in truth:
            vs_truth.append(q_pred - truth[key])
            label_noise.append(sample.q_mm - truth[key])
            if np.hypot(*sample.offset_mm[:2]) < 0.3:
                near.append(q_pred - truth[key])
    return {
        "checkpoint": str(checkpoint),
        "validation_insertions": held_out,
        "crops": len(samples),
        "val_rmse_vs_labels_mm": _rmse(vs_label),
        "rmse_vs_truth_mm": _rmse(vs_truth),
        "rmse_vs_truth_within_0.3mm_mm": _rmse(near),
        "label_noise_rmse_mm": _rmse(label_noise),
        "label_origin_error_mm": float(np.mean(origin_errors)) if origin_errors else None,
        "training": {k: model.metadata[k] for k in ("architecture", "epochs_run", "best_epoch", "stop_reason", "train_seconds", "val_rmse_mm")},
    }
