"""A model's error on the insertions collected after it trained: held out by time, not by a draw.

While a provisional model servoes, the cell goes on collecting, and each new insertion is one the
model has never seen (another board, another lamp), labelled by the same centre refinement as the
ones it held out. Its camera views are clusters like those (`core.error_estimate`), so they join the
held-out ones in the same bound, for the price of one forward pass over their crops."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.dataset import CropParameters, Dataset, DatasetError
from core.error_estimate import Cluster, clusters_of
from core.predictor import Predictor
from core.workspace import METRICS_FILE

BATCH = 64  # crops per forward pass: a few MB of input, whatever the collection's size


def unseen_insertions(metrics: Mapping[str, Any], collected: Sequence[int]) -> list[int]:
    """The collected insertions that a model neither trained nor was validated on."""
    seen = {int(i) for i in metrics.get("train_insertions", [])} | {int(i) for i in metrics.get("validation_insertions", [])}
    return [i for i in collected if i not in seen]


def insertion_clusters(predictor: Predictor, dataset_root: Path, crop: CropParameters, insertions: Sequence[int]) -> list[Cluster]:
    """The model's error (mm) on each of these insertions' camera views. Reads its own view of the
    dataset (the collection may be committing the next insertion meanwhile)."""
    dataset = Dataset(dataset_root)
    missing = sorted(set(insertions) - set(dataset.insertion_ids()))
    if missing:
        raise DatasetError(f"{dataset.insertions_dir}: insertions {missing} are not committed")
    samples = dataset.samples(crop, insertions)
    errors: list[float] = []
    for start in range(0, len(samples), BATCH):
        batch = samples[start : start + BATCH]
        crops: list[NDArray[np.uint8]] = []
        for sample in batch:
            path = dataset_root / sample.image
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise DatasetError(f"{path}: missing or unreadable crop")
            crops.append(np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8))
        predicted = predictor.predict(crops)
        errors.extend((float(y) - sample.y) * crop.span_mm for sample, y in zip(batch, predicted, strict=True))
    return clusters_of([(sample.insertion, sample.camera) for sample in samples], errors)


def held_out_and_later(predictor: Predictor, model_dir: Path, dataset_root: Path, crop: CropParameters,
                       collected: Sequence[int]) -> tuple[list[Cluster], list[Cluster]]:
    """The model's own held-out views (from its training's metrics) and its views of the collected
    insertions it never saw (none: [])."""
    path = model_dir / METRICS_FILE
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: unreadable training metrics ({exc})") from None
    held_out = [Cluster.of(cluster) for cluster in metrics.get("val_clusters", [])]
    later = unseen_insertions(metrics, collected)
    return held_out, insertion_clusters(predictor, dataset_root, crop, later) if later else []
