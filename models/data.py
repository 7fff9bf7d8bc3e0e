"""Crops and labels as tensors, split by insertion (never by image)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from core.dataset import CropParameters, Dataset, DatasetError, Sample


@dataclass
class Split:
    train_ids: list[int]
    validation_ids: list[int]


def split_by_insertion(
    insertion_ids: list[int], validation_count: int, seed: int, validation_from: int | None = None
) -> Split:
    """Whole insertions go to validation, chosen by a seeded draw, so the gate measures
    generalization to new insertions; with `validation_from`, only from the insertions collected
    since (after drift, the gate must judge the model on the cell as it is now)."""
    candidates = [i for i in insertion_ids if validation_from is None or i >= validation_from]
    if validation_from is not None and len(candidates) < validation_count:
        raise DatasetError(
            f"{len(candidates)} insertions collected since insertion {validation_from}; validating on the new "
            f"data needs {validation_count}"
        )
    if len(insertion_ids) < validation_count + 1:
        raise DatasetError(
            f"{len(insertion_ids)} insertions collected; training needs at least {validation_count + 1} "
            f"({validation_count} held out for validation)"
        )
    rng = np.random.default_rng(seed)
    chosen = rng.choice(np.asarray(candidates), size=validation_count, replace=False)
    validation = sorted(int(i) for i in chosen)
    return Split([i for i in insertion_ids if i not in validation], validation)


@dataclass
class TensorSet:
    images: torch.Tensor  # (N, H, W, 3) uint8
    y: torch.Tensor  # (N,) float32
    insertions: torch.Tensor  # (N,) int64
    samples: list[Sample]


def load_tensors(dataset: Dataset, samples: list[Sample], crop: CropParameters) -> TensorSet:
    if not samples:
        raise DatasetError(f"{dataset.root}: no crops to load")
    images = np.empty((len(samples), crop.size_px, crop.size_px, 3), dtype=np.uint8)
    for i, sample in enumerate(samples):
        path = dataset.root / sample.image
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{path}: missing or unreadable crop")
        if image.shape[:2] != (crop.size_px, crop.size_px):
            raise DatasetError(f"{path}: crop is {image.shape[1]}x{image.shape[0]} px, expected {crop.size_px}")
        images[i] = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return TensorSet(
        images=torch.from_numpy(images),
        y=torch.tensor([s.y for s in samples], dtype=torch.float32),
        insertions=torch.tensor([s.insertion for s in samples], dtype=torch.int64),
        samples=samples,
    )


def dataset_at(path: Path) -> Dataset:
    if not (path / "insertions").is_dir():
        raise DatasetError(f"{path}: no collected insertions here")
    return Dataset(path)
