"""Training with early stopping on held-out insertions; run as `python -m models.train` in its own process."""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional

from core.dataset import Dataset, DatasetError
from core.error_estimate import Cluster, clusters_of
from core.errors import ModelError
from core.training import CHECKPOINT, METRICS, TrainConfig, add_training_job_arguments, training_job_config
from core.workspace import write_atomic, write_json_atomic
from models.data import Split, TensorSet, load_tensors, split_by_insertion
from models.regressor import Y_SCALE, Ensemble, build_regressor, compute_device, to_input

FORMAT_VERSION = 1


def augment(batch: torch.Tensor, generator: torch.Generator, max_shift: int) -> torch.Tensor:
    """Brightness/contrast jitter and small shifts of the whole crop. Both keep the label exact:
    the error is the pins' offset from the holes, which a shift of the whole picture preserves."""
    x = batch.permute(0, 3, 1, 2).float().div_(255.0)
    n = x.shape[0]
    gain = torch.empty(n, 1, 1, 1).uniform_(0.75, 1.25, generator=generator)
    bias = torch.empty(n, 1, 1, 1).uniform_(-0.08, 0.08, generator=generator)
    x = (x * gain + bias).clamp_(0.0, 1.0)
    if max_shift > 0:
        padded = functional.pad(x, (max_shift,) * 4, mode="replicate")
        offsets = torch.randint(0, 2 * max_shift + 1, (n, 2), generator=generator)
        h, w = x.shape[2], x.shape[3]
        x = torch.stack([padded[i, :, dy : dy + h, dx : dx + w] for i, (dy, dx) in enumerate(offsets.tolist())])
    return (x.mul(255.0)).round_().to(torch.uint8).permute(0, 2, 3, 1)


def augment_shift_px(config: TrainConfig) -> int:
    """The training's `shift_augment_mm` in the crop's pixels."""
    return round(config.training.shift_augment_mm / config.crop.span_mm * config.crop.size_px)


def predict(model: nn.Module, images: torch.Tensor, batch_size: int = 64, input_px: int | None = None) -> torch.Tensor:
    model.eval()
    device = next(model.parameters()).device
    outputs = []
    with torch.inference_mode():
        for start in range(0, images.shape[0], batch_size):
            x = to_input(images[start : start + batch_size], input_px).to(device).contiguous(memory_format=torch.channels_last)
            outputs.append(model(x).squeeze(1).cpu() * Y_SCALE)
    return torch.cat(outputs)


def rmse(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.sqrt(torch.mean((a - b) ** 2)))


def save_atomic(obj: Any, path: Path) -> None:
    if path.suffix == ".json":
        write_json_atomic(path, obj)
    else:
        write_atomic(path, lambda tmp: torch.save(obj, tmp))


def _read_checkpoint(checkpoint: Path, config: TrainConfig, use: str, relation: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """A saved model's metadata and weights, refused unless it is this job's network at this job's input size."""
    try:
        saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
        metadata, state = saved["metadata"], saved["state_dict"]
    except Exception as exc:  # torch raises many types for a truncated or foreign file
        raise ModelError(f"{checkpoint}: not a readable servocell model {use} ({type(exc).__name__}: {exc})") from None
    if metadata.get("architecture") != config.training.architecture or metadata.get("input_px") != config.training.input_px:
        raise ModelError(f"{checkpoint}: a {metadata.get('architecture')} at {metadata.get('input_px')} px cannot {relation} "
                         f"{config.training.architecture} at {config.training.input_px} px")
    return metadata, state


def _warm_start(model: nn.Module, checkpoint: Path, config: TrainConfig) -> None:
    """Start from another model's weights (one trained on the cell's other components, say)."""
    metadata, state = _read_checkpoint(checkpoint, config, "to start from", "start a")
    if int(metadata.get("ensemble_members", 1)) != config.training.ensemble_members:
        raise ModelError(f"{checkpoint}: an ensemble of {metadata.get('ensemble_members', 1)} cannot start one of "
                         f"{config.training.ensemble_members}")
    model.load_state_dict(state)


@dataclass(eq=False)  # one network's outcome: the same only when it is the same object
class _Member:
    state: dict[str, Any]
    best: dict[str, Any]
    history: list[dict[str, Any]]
    stop_reason: str


def _fit_member(
    model: nn.Module, train_set: TensorSet, val_set: TensorSet, config: TrainConfig, seed: int, member: int,
    report: Callable[[dict[str, Any]], None] | None,
) -> _Member:
    """One network's cosine schedule over the epochs that fit `config.training.max_minutes` (re-planned after
    every epoch); the weights of its best epoch on the held-out insertions."""
    budget_s = config.training.max_minutes * 60
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    device = next(model.parameters()).device
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.training.learning_rate, weight_decay=config.training.weight_decay)
    # From scratch, Adam at 1e-3 learns fast but its validation error jumps by 3x between epochs;
    # a cosine decay to zero over the planned epochs settles it (docs/learning.md, "Training defaults").
    planned_epochs = config.training.max_epochs
    started = time.monotonic()
    best: dict[str, Any] = {"val_rmse_y": math.inf, "epoch": -1}
    best_state = copy.deepcopy(model.state_dict())
    history: list[dict[str, Any]] = []
    stale = 0
    stop_reason = "max_epochs"
    n = train_set.images.shape[0]
    shift_px = augment_shift_px(config)
    for epoch in range(config.training.max_epochs):
        if epoch >= planned_epochs:
            stop_reason = "time_budget"
            break
        for group in optimizer.param_groups:
            group["lr"] = config.training.learning_rate * 0.5 * (1 + math.cos(math.pi * epoch / planned_epochs))
        model.train()
        order = torch.randperm(n, generator=generator)
        total, count = 0.0, 0
        for start in range(0, n, config.training.batch_size):
            index = order[start : start + config.training.batch_size]
            if index.numel() < 2:
                continue  # batch norm needs two samples
            images = train_set.images[index]
            if config.augment:
                images = augment(images, generator, shift_px)
            target = (train_set.y[index] / Y_SCALE).to(device)
            x = to_input(images, config.training.input_px).to(device).contiguous(memory_format=torch.channels_last)
            loss = functional.mse_loss(model(x).squeeze(1), target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * index.numel()
            count += index.numel()
        val_rmse_y = rmse(predict(model, val_set.images, input_px=config.training.input_px), val_set.y)
        # The schedule is re-planned after every epoch from the mean epoch so far and the time left, so
        # that the cosine ends where the budget does even when the machine slows down mid-training
        # (a shared controller): the last epochs always run at a low rate.
        elapsed_s = time.monotonic() - started
        fits = int(max(budget_s - elapsed_s, 0.0) / (elapsed_s / (epoch + 1)))
        planned_epochs = max(epoch + 1, min(config.training.max_epochs, epoch + 1 + fits))
        entry = {
            "epoch": epoch,
            "member": member,
            "train_rmse_y": math.sqrt(total / max(count, 1)) * Y_SCALE,
            "val_rmse_y": val_rmse_y,
            "val_rmse_mm": val_rmse_y * config.crop.span_mm,
            "learning_rate": optimizer.param_groups[0]["lr"],
            "planned_epochs": planned_epochs,
            "elapsed_s": round(time.monotonic() - started, 2),
        }
        history.append(entry)
        if report is not None:
            report(entry)
        if val_rmse_y < best["val_rmse_y"]:
            best = {"val_rmse_y": val_rmse_y, "epoch": epoch}
            best_state = copy.deepcopy(model.state_dict())
            stale = 0
        elif epoch + 1 > math.ceil(planned_epochs / 2):
            # While the learning rate is still high the validation error jumps about: only epochs in
            # the second half of the planned schedule count against the patience.
            stale += 1
        if config.training.patience is not None and stale >= config.training.patience:
            stop_reason = "early_stopping"
            break
        if time.monotonic() - started > budget_s:
            stop_reason = "time_budget"
            break
        if epoch + 1 == planned_epochs and planned_epochs < config.training.max_epochs:
            stop_reason = "time_budget"
    if config.training.keep_epoch == "last" and history:
        return _Member(copy.deepcopy(model.state_dict()), {"val_rmse_y": history[-1]["val_rmse_y"], "epoch": history[-1]["epoch"]},
                       history, stop_reason)
    return _Member(best_state, best, history, stop_reason)


def held_out_clusters(errors_mm: torch.Tensor, val_set: TensorSet) -> list[Cluster]:
    """The held-out errors by insertion and camera (the gate's independent figures)."""
    return clusters_of([(sample.insertion, sample.camera) for sample in val_set.samples], errors_mm.double().tolist())


MEMBER_LEARNT_FACTOR = 1.5


def _members_that_learnt(fitted: list[_Member]) -> list[_Member]:
    """The ensemble's networks whose held-out error is within 1.5x the best one's: a network that did
    not learn (its training error flat at the labels' spread, say) would drag the mean towards its error."""
    best = min(member.best["val_rmse_y"] for member in fitted)
    return [member for member in fitted if member.best["val_rmse_y"] <= MEMBER_LEARNT_FACTOR * best]


def _networks_to_extend(checkpoint: Path, config: TrainConfig) -> tuple[list[nn.Module], list[int]]:
    """The networks of the model `config.extend_from` names, and the insertions it held out."""
    metadata, state = _read_checkpoint(checkpoint, config, "to extend", "be extended with")
    count = int(metadata.get("ensemble_members", 1))
    if count >= config.training.ensemble_members:
        raise ModelError(f"{checkpoint}: already {count} networks; nothing to add for an ensemble of {config.training.ensemble_members}")
    model = build_regressor(config.training.architecture, config.training.weights, count, config.training.input_px)  # type: ignore[arg-type]
    model.load_state_dict(state)
    return (list(model.members) if isinstance(model, Ensemble) else [model]), [int(i) for i in metadata["validation_insertions"]]


def train(
    dataset_dir: Path, out_dir: Path, config: TrainConfig, report: Callable[[dict[str, Any]], None] | None = None,
    init_checkpoint: Path | None = None,
) -> dict[str, Any]:
    """`init_checkpoint`: where `config.init_from` (or `config.extend_from`) is on this machine, when
    it was copied here. With `config.training.ensemble_members` > 1, that many networks from different
    seeds, one after the other, each on the whole time budget, served as their mean; the held-out
    error is the ensemble's. With `config.extend_from`, that model's networks are the ensemble's first
    ones (judged again on the insertions it held out) and only the others are trained."""
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.training.seed)
    crop = config.crop
    dataset = Dataset(dataset_dir)
    samples = dataset.samples(crop)
    existing: list[nn.Module] = []
    if config.extend_from is not None:
        existing, held_out = _networks_to_extend(init_checkpoint or Path(config.extend_from), config)
        missing = sorted(set(held_out) - set(dataset.insertion_ids()))
        if missing:
            raise DatasetError(f"{dataset.root}: the model to extend held out insertions {missing}, which are not in the dataset")
        split = Split([i for i in dataset.insertion_ids() if i not in held_out], held_out)
    else:
        split = split_by_insertion(dataset.insertion_ids(), config.training.validation_insertions, config.training.seed,
                                   config.validation_from)
    train_set: TensorSet = load_tensors(dataset, [s for s in samples if s.insertion in split.train_ids], crop)
    val_set: TensorSet = load_tensors(dataset, [s for s in samples if s.insertion in split.validation_ids], crop)
    device = compute_device()
    new_count = config.training.ensemble_members - len(existing)
    model = build_regressor(config.training.architecture, config.training.weights, new_count, config.training.input_px)  # type: ignore[arg-type]
    if config.init_from is not None:
        _warm_start(model, init_checkpoint or Path(config.init_from), config)
    model = model.to(device).to(memory_format=torch.channels_last)  # a quarter faster on the CPU (oneDNN)
    new_networks = list(model.members) if isinstance(model, Ensemble) else [model]
    started = time.monotonic()
    fitted: list[_Member] = []
    for network in existing:
        network.to(device).to(memory_format=torch.channels_last)
        judged = rmse(predict(network, val_set.images, input_px=config.training.input_px), val_set.y)
        fitted.append(_Member(copy.deepcopy(network.state_dict()), {"val_rmse_y": judged, "epoch": None}, [], "extended"))
    for network in new_networks:
        member = len(fitted)
        fitted.append(_fit_member(network, train_set, val_set, config, config.training.seed + member, member, report))
        network.load_state_dict(fitted[-1].state)
    networks = existing + new_networks
    model = networks[0] if len(networks) == 1 else Ensemble(networks)
    kept = _members_that_learnt(fitted)
    if len(kept) < len(fitted):
        learnt = [network for network, member in zip(networks, fitted, strict=True) if member in kept]
        model = learnt[0] if len(learnt) == 1 else Ensemble(learnt)
    predicted = predict(model, val_set.images, input_px=config.training.input_px)
    val_rmse_y = kept[0].best["val_rmse_y"] if len(kept) == 1 else rmse(predicted, val_set.y)
    clusters = held_out_clusters((predicted - val_set.y) * config.crop.span_mm, val_set)
    model.cpu()
    out_dir.mkdir(parents=True, exist_ok=True)
    metadata = {
        "format": FORMAT_VERSION,
        "component": config.component,
        "recipe_hash": config.recipe_hash,
        "architecture": config.training.architecture,
        "weights": config.training.weights,
        "input_px": config.training.input_px,
        "ensemble_members": len(kept),
        "trained_on": device.type,
        "init_from": config.init_from,
        "extended_from": config.extend_from,
        "crop": crop.as_dict(),
        "y_scale": Y_SCALE,
        "val_rmse_y": val_rmse_y,
        "val_rmse_mm": val_rmse_y * config.crop.span_mm,
        "val_clusters": [cluster.as_dict() for cluster in clusters],  # what the gate's confidence rests on (core.error_estimate)
        "member_val_rmse_mm": [m.best["val_rmse_y"] * config.crop.span_mm for m in fitted],
        "members_kept": [fitted.index(m) for m in kept],
        "best_epoch": fitted[-1].best["epoch"],
        "epochs_run": sum(len(m.history) for m in fitted),
        "stop_reason": fitted[-1].stop_reason,
        "train_insertions": split.train_ids,
        "validation_insertions": split.validation_ids,
        "train_crops": int(train_set.images.shape[0]),
        "validation_crops": int(val_set.images.shape[0]),
        "train_seconds": round(time.monotonic() - started, 2),
        "config": config.model_dump(),
    }
    save_atomic({"metadata": metadata, "state_dict": model.state_dict()}, out_dir / CHECKPOINT)
    save_atomic({**metadata, "history": [entry for m in fitted for entry in m.history]}, out_dir / METRICS)
    return metadata


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train a servoing regressor from a collected dataset.")
    add_training_job_arguments(parser)
    args = parser.parse_args(argv)
    config = training_job_config(args)
    if config is None:
        return 3
    try:
        metadata = train(args.dataset, args.out, config, report=lambda entry: print(json.dumps(entry), flush=True))
    except (DatasetError, ModelError) as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    from models.export import export_beside

    exported = export_beside(args.out / CHECKPOINT)
    print(json.dumps({"done": True, "val_rmse_mm": metadata["val_rmse_mm"], "onnx": exported}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
