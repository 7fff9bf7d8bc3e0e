"""Training, early stopping, checkpoints and their refusal, on a tiny synthetic dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.dataset import CropParameters, Dataset, DatasetError
from core.errors import ModelError
from core.training import CHECKPOINT, TrainConfig
from models.data import split_by_insertion
from models.inference import ServoModel
from models.regressor import build_regressor
from models.train import train

SIZE = 32
CROP = {"size_px": SIZE, "span_mm": 5.0}


def synthetic_dataset(root: Path, insertions: int = 4, samples: int = 12, seed: int = 0, random_labels: bool = False) -> Dataset:
    """A bright bar whose horizontal position encodes y (as pins move across a hole)."""
    rng = np.random.default_rng(seed)
    dataset = Dataset(root).open()
    for _ in range(insertions):
        pending = dataset.begin({"crop": CROP, "label_origin_mm": [0, 0, 0], "cameras": {}})
        for i in range(samples):
            y = float(rng.uniform(-0.2, 0.2))
            image = np.zeros((SIZE, SIZE, 3), dtype=np.uint8)
            x = int(round(SIZE / 2 + y * SIZE))
            image[:, max(0, x - 1) : x + 2] = 220
            label = float(rng.uniform(-0.2, 0.2)) if random_labels else y
            pending.add(i, "cam", image, y=label, q_mm=label * 5.0, offset_mm=np.zeros(3), capture={})
        pending.commit()
    return dataset


def config(**changes: object) -> TrainConfig:
    base = {"component": "test", "recipe_hash": "abc", "crop_size_px": SIZE, "crop_span_mm": 5.0,
            "max_epochs": 2, "batch_size": 8, "validation_insertions": 1, "threads": 1}
    return TrainConfig.model_validate({**base, **changes})


def test_split_is_by_whole_insertion_and_seeded() -> None:
    split = split_by_insertion(list(range(10)), 2, seed=3)
    assert len(split.validation_ids) == 2 and not set(split.validation_ids) & set(split.train_ids)
    assert sorted(split.validation_ids + split.train_ids) == list(range(10))
    assert split == split_by_insertion(list(range(10)), 2, seed=3)
    with pytest.raises(DatasetError, match="needs at least 3"):
        split_by_insertion([0, 1], 2, seed=0)


def test_training_writes_a_checkpoint_that_loads_and_predicts(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset")
    metadata = train(dataset.root, tmp_path / "model", config())
    assert metadata["epochs_run"] == 2 and metadata["crop"] == CROP
    assert len(metadata["validation_insertions"]) == 1
    assert not set(metadata["validation_insertions"]) & set(metadata["train_insertions"])
    assert metadata["val_rmse_mm"] == pytest.approx(metadata["val_rmse_y"] * 5.0)
    model = ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(**CROP), "abc")
    y = model.predict([np.zeros((SIZE, SIZE, 3), dtype=np.uint8)] * 2)
    assert y.shape == (2,) and np.all(np.isfinite(y))


def test_early_stopping_ends_training_when_validation_stops_improving(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset", random_labels=True)
    metadata = train(dataset.root, tmp_path / "model", config(max_epochs=16, patience=1, learning_rate=3e-3))
    assert metadata["stop_reason"] == "early_stopping"
    assert 8 <= metadata["epochs_run"] < 16, "not before half the planned schedule, while the learning rate is high"
    history = [h["val_rmse_y"] for h in json.loads((tmp_path / "model" / "metrics.json").read_text())["history"]]
    assert history[-1] >= min(history[:-1]), "it stopped on an epoch without improvement"


def test_bad_model_files_are_refused_clearly(tmp_path: Path) -> None:
    crop = CropParameters(**CROP)
    with pytest.raises(ModelError, match="model file not found"):
        ServoModel.load(tmp_path / "missing.pt", crop, "abc")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="not a readable servocell model"):
        ServoModel.load(corrupt, crop, "abc")
    dataset = synthetic_dataset(tmp_path / "dataset", insertions=2, samples=4)
    train(dataset.root, tmp_path / "model", config(max_epochs=1))
    with pytest.raises(ModelError, match="trained on crops .* the recipe asks for"):
        ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(size_px=128, span_mm=5.0), "abc")


def test_imagenet_weights_missing_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(ModelError, match="ImageNet weights for resnet18 are not on this machine"):
        build_regressor("resnet18", "imagenet")
