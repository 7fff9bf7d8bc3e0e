"""Training the cell's prior (core/prior.py): one network on every source component's insertions,
and, for its estimate on a component it never saw, one network per source trained on the others."""

from __future__ import annotations

import json
import logging
import math
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from core.dataset import CropParameters, Dataset, DatasetError
from core.prior import PriorRecord, PriorSource, PriorVersion, load_prior, prior_dir, save_prior
from core.recipe import Training
from core.training import TrainConfig
from core.workspace import CHECKPOINT_FILE, METRICS_FILE, MODELS_DIR
from models.data import load_tensors
from models.inference import ServoModel

logger = logging.getLogger(__name__)

SAMPLES_PER_INSERTION = 25  # of each insertion's samples (both cameras of each): they share its board and lamp, so more insertions teach more than more samples of one
PRIOR_SEED = 0


def merged_view(sources: Mapping[str, Path], view: Path, crop: CropParameters, samples_per_insertion: int | None,
                rng: np.random.Generator) -> None:
    """The sources' insertions as one dataset under `view` (crops linked, not copied), each labelled in
    `crop`'s terms (its labels are fractions of the crop, which no span changes), with at most
    `samples_per_insertion` of each insertion's samples (None: all)."""
    next_id = 0
    for component, dataset_dir in sources.items():
        dataset = Dataset(dataset_dir)
        for insertion in dataset.insertion_ids():
            labels = dataset.labels(insertion)
            chosen = _chosen_samples(labels["samples"], samples_per_insertion, rng)
            out = view / "insertions" / f"{next_id:06d}"
            out.mkdir(parents=True)
            source_dir = dataset.insertions_dir / f"{insertion:06d}"
            for entry in chosen:
                (out / entry["image"]).symlink_to((source_dir / entry["image"]).resolve())
            merged = {**labels, "insertion": next_id, "crop": crop.as_dict(), "samples": chosen,
                      "prior_source": {"component": component, "insertion": insertion}}
            (out / "labels.json").write_text(json.dumps(merged), encoding="utf-8")
            next_id += 1


def _chosen_samples(entries: list[dict[str, Any]], count: int | None, rng: np.random.Generator) -> list[dict[str, Any]]:
    samples = sorted({int(entry["sample"]) for entry in entries})
    if count is not None and len(samples) > count:
        samples = sorted(int(s) for s in rng.choice(np.asarray(samples), size=count, replace=False))
    keep = set(samples)
    return [entry for entry in entries if int(entry["sample"]) in keep]


def _config(training: Training, crop: CropParameters, validation_insertions: int) -> TrainConfig:
    changed = Training.model_validate({**training.model_dump(), "ensemble_members": 1, "validation_insertions": validation_insertions})
    return TrainConfig(component="prior", recipe_hash="prior", crop=crop, training=changed)


def error_on(checkpoint: Path, dataset_dir: Path, batch: int = 256) -> float:
    """A model's RMSE, as a fraction of the crop, on every crop of a dataset (whatever its span)."""
    dataset = Dataset(dataset_dir)
    samples = dataset.samples()
    if not samples:
        raise DatasetError(f"{dataset_dir}: no crops to judge the prior on")
    size = int(dataset.labels(samples[0].insertion)["crop"]["size_px"])
    tensors = load_tensors(dataset, samples, CropParameters(size, 1.0))
    model = ServoModel.load_unchecked(checkpoint)
    images = tensors.images.numpy()
    predicted = np.concatenate([model.predict(list(images[start:start + batch])) for start in range(0, len(images), batch)])
    return float(np.sqrt(np.mean((predicted - tensors.y.numpy().astype(np.float64)) ** 2)))


def train_prior(
    workspace_root: Path, sources: Mapping[str, Path], training: Training, crop_size_px: int,
    samples_per_insertion: int = SAMPLES_PER_INSERTION, report: Callable[[str], None] | None = None,
) -> PriorVersion:
    """A new prior version on `sources` (component -> dataset directory), recorded in the workspace's
    prior record; with two sources or more, each source's leave-one-component-out error first."""
    from models.export import export_beside
    from models.train import train

    if not sources:
        raise DatasetError(f"{workspace_root}: no component with {crop_size_px} px crops to train a prior on")
    say = report or (lambda text: logger.info("%s", text))
    spans = {name: _span_of(path) for name, path in sources.items()}
    crop = CropParameters(crop_size_px, round(statistics.fmean(spans.values()), 3))
    record = load_prior(workspace_root)
    version = 1 + max((v.version for v in record.versions), default=0)
    root = prior_dir(workspace_root)
    root.mkdir(parents=True, exist_ok=True)
    loco: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix=".training-", dir=root) as scratch:
        work = Path(scratch)
        if len(sources) >= 2:
            for held in sources:
                others = {name: path for name, path in sources.items() if name != held}
                view = work / f"without-{held}"
                merged_view(others, view / "data", crop, samples_per_insertion, np.random.default_rng(PRIOR_SEED))
                started = time.monotonic()
                train(view / "data", view / "model", _config(training, crop, len(others)))
                loco[held] = error_on(view / "model" / CHECKPOINT_FILE, sources[held])
                say(f"without {held}: {loco[held] * spans[held]:.4f} mm on its {len(Dataset(sources[held]).insertion_ids())} "
                    f"insertions ({time.monotonic() - started:.0f} s)")
                shutil.rmtree(view)
        data = work / "all"
        merged_view(sources, data, crop, samples_per_insertion, np.random.default_rng(PRIOR_SEED))
        out = root / MODELS_DIR / f"v{version}"
        if out.exists():
            shutil.rmtree(out)
        started = time.monotonic()
        metadata = train(data, out, _config(training, crop, len(sources)))
        train_s = time.monotonic() - started
    _mark_prior(out, [name for name in sources], crop_size_px)
    export_beside(out / CHECKPOINT_FILE)
    entries = [PriorSource(component=name, insertions=len(Dataset(path).insertion_ids()), crop_span_mm=spans[name],
                           recipe_hash=_recipe_hash_of(path), loco_rmse_y=_rounded(loco.get(name)),
                           loco_rmse_mm=_rounded(None if name not in loco else loco[name] * spans[name]))
               for name, path in sources.items()]
    trained = PriorVersion(version=version, model=str((out / CHECKPOINT_FILE).relative_to(root)), architecture=training.architecture,
                           input_px=training.input_px, crop_size_px=crop_size_px, samples_per_insertion=samples_per_insertion,
                           sources=entries, trained_at=time.strftime("%Y-%m-%dT%H:%M:%S"), train_s=round(train_s, 1),
                           val_rmse_y=round(float(metadata["val_rmse_y"]), 6))
    save_prior(workspace_root, PriorRecord(versions=[*record.versions, trained]))
    return trained


def _mark_prior(model_dir: Path, components: list[str], crop_size_px: int) -> None:
    """The checkpoint says it is a prior, so that a loader checks only what a prior must fit (its crop size)."""
    import torch

    from core.workspace import write_atomic, write_json_atomic

    checkpoint = model_dir / CHECKPOINT_FILE
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
    saved["metadata"]["prior"] = {"components": components, "crop_size_px": crop_size_px}
    write_atomic(checkpoint, lambda tmp: torch.save(saved, tmp))
    metrics_path = model_dir / METRICS_FILE
    metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
    write_json_atomic(metrics_path, {**metrics, "prior": saved["metadata"]["prior"]})


def _span_of(dataset_dir: Path) -> float:
    dataset = Dataset(dataset_dir)
    spans = {float(dataset.labels(i)["crop"]["span_mm"]) for i in dataset.insertion_ids()}
    if len(spans) != 1:
        raise DatasetError(f"{dataset_dir}: insertions collected with crop spans {sorted(spans)}; move the dataset aside to recollect")
    return spans.pop()


def _recipe_hash_of(dataset_dir: Path) -> str | None:
    dataset = Dataset(dataset_dir)
    ids = dataset.insertion_ids()
    value = dataset.labels(ids[-1]).get("recipe_hash") if ids else None
    return None if value is None else str(value)


def _rounded(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, 6)


def train_workspace_prior(workspace_root: Path, training: Training, exclude: frozenset[str] = frozenset(), crop_size_px: int = 128,
                          samples_per_insertion: int = SAMPLES_PER_INSERTION,
                          report: Callable[[str], None] | None = None) -> PriorVersion:
    """A new prior version on every component of the workspace that can teach one (`core.prior.source_datasets`),
    under the prior's writer lock (a second training of it is refused)."""
    from core.prior import source_datasets
    from core.workspace import component_writer

    sources = source_datasets(workspace_root, crop_size_px, exclude)
    if not sources:
        raise DatasetError(f"{workspace_root}: no component with at least three insertions of {crop_size_px} px crops to "
                           "train a prior on")
    with component_writer(prior_dir(workspace_root), "prior"):
        if report is not None:
            report(f"training on {', '.join(sources)} ({samples_per_insertion} samples an insertion)")
        return train_prior(workspace_root, sources, training, crop_size_px, samples_per_insertion, report)


def main(argv: list[str] | None = None) -> int:
    """`python -m models.prior`: the background training a run starts (cell/running/prior_training.py)."""
    import argparse
    import os
    import sys

    from core.errors import CellError, ModelError
    from core.process import die_with_parent

    parser = argparse.ArgumentParser(description="Train the workspace's prior on every component configured there.")
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--crop-size-px", type=int, default=128)
    parser.add_argument("--parent-pid", type=int, default=None, help="end when this process ends")
    args = parser.parse_args(argv)
    if args.parent_pid is not None and not die_with_parent(args.parent_pid):
        print("error: the process that started this training has already ended", file=sys.stderr, flush=True)
        return 3
    try:
        version = train_workspace_prior(args.workspace, Training(), crop_size_px=args.crop_size_px,
                                        report=lambda text: print(text, flush=True))
    except (CellError, DatasetError, ModelError) as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    print(json.dumps({"done": True, "version": version.version, "pid": os.getpid()}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
