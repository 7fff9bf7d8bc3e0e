from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.dataset import CropParameters, Dataset, DatasetError

CROP = {"size_px": 16, "span_mm": 5.0}


def add_insertion(dataset: Dataset, samples: int = 3, commit: bool = True) -> int:
    pending = dataset.begin({"crop": CROP, "label_origin_mm": [0, 0, 0], "cameras": {}})
    for i in range(samples):
        for camera in ("cam_left", "cam_right"):
            crop = np.full((16, 16, 3), 10 * i, dtype=np.uint8)
            pending.add(i, camera, crop, y=0.01 * i, q_mm=0.05 * i, offset_mm=np.array([0.1 * i, 0, 0.2]), capture={})
    if commit:
        pending.commit()
    return pending.insertion


def test_commit_makes_an_insertion_visible_at_once(tmp_path: Path) -> None:
    dataset = Dataset(tmp_path / "dataset").open()
    assert dataset.insertion_ids() == []
    first = add_insertion(dataset)
    assert dataset.insertion_ids() == [first] == [0]
    samples = dataset.samples(CropParameters(**CROP))
    assert len(samples) == 6 and {s.camera for s in samples} == {"cam_left", "cam_right"}
    assert all((dataset.root / s.image).is_file() for s in samples)
    index = json.loads((dataset.root / "index.json").read_text())
    assert index["insertions"] == [0] and len(index["samples"]) == 6


def test_interrupted_collection_is_discarded_and_the_next_run_continues(tmp_path: Path) -> None:
    dataset = Dataset(tmp_path / "dataset").open()
    add_insertion(dataset)
    add_insertion(dataset, commit=False)  # the process dies mid-collection
    assert dataset.insertion_ids() == [0]
    assert list(dataset.root.glob(".pending-*"))
    reopened = Dataset(tmp_path / "dataset").open()
    assert not list(reopened.root.glob(".pending-*"))
    assert reopened.next_insertion_id() == 1
    add_insertion(reopened)
    assert reopened.insertion_ids() == [0, 1]
    assert len(reopened.samples()) == 12


def test_inconsistent_datasets_are_refused_with_the_file_named(tmp_path: Path) -> None:
    dataset = Dataset(tmp_path / "dataset").open()
    add_insertion(dataset)
    with pytest.raises(DatasetError, match="collected with crop"):
        dataset.samples(CropParameters(size_px=128, span_mm=5.0))
    labels = dataset.insertions_dir / "000000" / "labels.json"
    labels.write_text("{ not json")
    with pytest.raises(DatasetError, match=str(labels)):
        dataset.samples()


def test_a_packed_dataset_holds_what_training_reads_and_nothing_in_progress(tmp_path: Path) -> None:
    from core.packing import unpack_directory

    dataset = Dataset(tmp_path / "dataset").open()
    add_insertion(dataset)
    add_insertion(dataset)
    (dataset.insertions_dir / "000001" / "truth.json").write_text("{}")  # a simulator's, beside the labels
    add_insertion(dataset, commit=False)  # being collected while the training is sent off
    written = unpack_directory(dataset.packed(), tmp_path / "elsewhere")
    copy = Dataset(tmp_path / "elsewhere")
    assert copy.insertion_ids() == [0, 1] and copy.indexed_insertions() == [0, 1]
    assert copy.samples(CropParameters(**CROP)) == dataset.samples(CropParameters(**CROP))
    assert all((copy.root / s.image).read_bytes() == (dataset.root / s.image).read_bytes() for s in dataset.samples())
    assert not any(path.name == "truth.json" or ".pending" in str(path) for path in written)
