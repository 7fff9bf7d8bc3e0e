"""The self-supervised dataset of one component, committed atomically per insertion.

    dataset/
      insertions/000003/            one committed insertion
        labels.json                 crop parameters, the successful position, one entry per crop
        s0042_cam_left.png          the crops
      .pending-000004/              an insertion being collected (removed on the next open)
      index.json                    all committed entries, rewritten after every commit

An insertion becomes visible only by the rename of its finished directory, so a crash loses at
most the insertion in progress and never leaves a half-labelled one."""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from core.packing import pack_files
from core.workspace import write_json_atomic

if TYPE_CHECKING:
    from core.recipe import Recipe

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1


class DatasetError(Exception):
    """The dataset on disk is unusable; the message names the file."""


@dataclass(frozen=True)
class CropParameters:
    size_px: int
    span_mm: float
    pin: int | None = None  # the pin whose hole the crops are centred on (None: the component's origin)

    @classmethod
    def of(cls, recipe: Recipe) -> CropParameters:
        """The crops a recipe's servoing asks for (the dataset and every model must match them)."""
        return cls(recipe.servo.crop_size_px, recipe.servo.crop_span_mm, recipe.servo.crop_pin)

    def as_dict(self) -> dict[str, Any]:
        values = asdict(self)
        if self.pin is None:  # as datasets and models recorded it before crops could be centred on a pin
            del values["pin"]
        return values


@dataclass(frozen=True)
class Sample:
    insertion: int
    sample: int
    camera: str
    y: float  # normalized label q f / (r z)
    q_mm: float
    offset_mm: tuple[float, float, float]  # sampled TCP minus the successful TCP, cell frame
    image: str  # path relative to the dataset directory


class PendingInsertion:
    """Crops and labels of one insertion in progress; `commit()` makes it part of the dataset."""

    def __init__(self, dataset: Dataset, insertion: int, metadata: dict[str, Any]) -> None:
        self._dataset = dataset
        self.insertion = insertion
        self.directory = dataset.root / f".pending-{insertion:06d}"
        if self.directory.exists():
            shutil.rmtree(self.directory)
        self.directory.mkdir(parents=True)
        self._metadata = metadata
        self._entries: list[dict[str, Any]] = []

    def add(self, sample: int, camera: str, crop: NDArray[np.uint8], y: float, q_mm: float,
            offset_mm: NDArray[np.float64], capture: dict[str, Any]) -> None:
        name = f"s{sample:04d}_{camera}.png"
        if not cv2.imwrite(str(self.directory / name), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {self.directory / name}")
        self._entries.append({
            "sample": sample, "camera": camera, "y": float(y), "q_mm": float(q_mm),
            "offset_mm": [float(v) for v in offset_mm], "image": name, "capture": capture,
        })

    @property
    def count(self) -> int:
        return len(self._entries)

    def commit(self) -> Path:
        labels = {"format": FORMAT_VERSION, "insertion": self.insertion, **self._metadata, "samples": self._entries}
        path = self.directory / "labels.json"
        with path.open("w", encoding="utf-8") as stream:
            json.dump(labels, stream)
            stream.flush()
            os.fsync(stream.fileno())
        final = self._dataset.insertions_dir / f"{self.insertion:06d}"
        self._dataset.insertions_dir.mkdir(parents=True, exist_ok=True)
        os.replace(self.directory, final)
        self._dataset.forget_listing()
        self._dataset.write_index()
        logger.info("dataset: committed insertion %d (%d crops) to %s", self.insertion, len(self._entries), final)
        return final

    def discard(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)


class Dataset:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.insertions_dir = root / "insertions"
        self._ids: list[int] | None = None

    def open(self) -> Dataset:
        """Create the directory; drop what an interrupted collection left behind."""
        self.root.mkdir(parents=True, exist_ok=True)
        for stale in self.root.glob(".pending-*"):
            logger.warning("dataset: discarding the unfinished insertion in %s", stale)
            shutil.rmtree(stale, ignore_errors=True)
        self._ids = None
        if self.insertion_ids() != self.indexed_insertions():
            # the rename is the commit: a crash between it and the index rewrite leaves the index behind
            logger.warning("dataset: index.json does not list %s; rebuilding it", self.insertions_dir)
            self.write_index()
        return self

    def indexed_insertions(self) -> list[int]:
        """The insertions index.json lists ([] when there is none or it is unreadable)."""
        try:
            data = json.loads((self.root / "index.json").read_text(encoding="utf-8"))
            return [int(i) for i in data["insertions"]]
        except (OSError, ValueError, KeyError, TypeError):
            return []

    def insertion_ids(self) -> list[int]:
        """Committed insertions (listed once, then kept up to date by this process's commits)."""
        if self._ids is None:
            directory = self.insertions_dir
            self._ids = sorted(int(p.name) for p in directory.iterdir() if p.is_dir() and p.name.isdigit()) if directory.is_dir() else []
        return list(self._ids)

    def forget_listing(self) -> None:
        self._ids = None

    def packed(self) -> bytes:
        """What a training reads (the index, each committed insertion's labels and crops) as one
        tar, while a collection may go on: the index is read first, then the insertions listed (a
        commit renames before it re-indexes, so every insertion the index names is there); an
        insertion in progress is left out, and so is anything beside the labels (a simulator's truth)."""
        index = self.root / "index.json"
        contents = {"index.json": index.read_bytes()} if index.is_file() else {}
        self.forget_listing()
        files = []
        for insertion in self.insertion_ids():
            directory = Path("insertions") / f"{insertion:06d}"
            files += [directory / "labels.json", *(directory / str(e["image"]) for e in self.labels(insertion)["samples"])]
        return pack_files(self.root, files, contents)

    def next_insertion_id(self) -> int:
        ids = self.insertion_ids()
        return ids[-1] + 1 if ids else 0

    def begin(self, metadata: dict[str, Any]) -> PendingInsertion:
        return PendingInsertion(self, self.next_insertion_id(), metadata)

    def labels(self, insertion: int) -> dict[str, Any]:
        path = self.insertions_dir / f"{insertion:06d}" / "labels.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: unreadable labels ({exc})") from None
        if data.get("format") != FORMAT_VERSION or not isinstance(data.get("samples"), list):
            raise DatasetError(f"{path}: not a servocell labels file of format {FORMAT_VERSION}")
        return data

    def samples(self, crop: CropParameters | None = None, insertions: Sequence[int] | None = None) -> list[Sample]:
        """Every committed crop (of `insertions`, where given); with `crop`, refuses insertions
        collected with other parameters."""
        result: list[Sample] = []
        for insertion in self.insertion_ids() if insertions is None else insertions:
            data = self.labels(insertion)
            if crop is not None and data.get("crop") != crop.as_dict():
                raise DatasetError(
                    f"{self.insertions_dir / f'{insertion:06d}' / 'labels.json'}: collected with crop "
                    f"{data.get('crop')}, the recipe asks for {crop.as_dict()}; move the dataset aside to recollect"
                )
            for entry in data["samples"]:
                result.append(Sample(
                    insertion=insertion, sample=int(entry["sample"]), camera=str(entry["camera"]),
                    y=float(entry["y"]), q_mm=float(entry["q_mm"]), offset_mm=tuple(entry["offset_mm"]),
                    image=f"insertions/{insertion:06d}/{entry['image']}",
                ))
        return result

    def write_index(self) -> None:
        entries = [
            {**asdict(sample), "offset_mm": list(sample.offset_mm)} for sample in self.samples()
        ]
        write_json_atomic(self.root / "index.json", {"format": FORMAT_VERSION, "insertions": self.insertion_ids(), "samples": entries})
