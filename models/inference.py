"""Load a checkpoint, refuse it when it does not fit the recipe, predict y for a batch of crops."""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from core.dataset import CropParameters
from core.errors import ModelError
from models.regressor import build_regressor, compute_device, to_input

logger = logging.getLogger(__name__)


class ServoModel:
    def __init__(self, model: torch.nn.Module, metadata: dict[str, Any], path: Path) -> None:
        # channels-last runs the CPU's convolutions ~1.8x faster at inference (measured: 2 crops of
        # 128 px through resnet18, 24 ms instead of 43 ms on 2 cores); training is faster without.
        self.device = compute_device()
        self._model = model.eval().to(self.device).to(memory_format=torch.channels_last)
        self.metadata = metadata
        self.path = path
        self.last_inference_s = 0.0

    @classmethod
    def load(cls, path: Path, crop: CropParameters, recipe_hash: str, threads: int = 2) -> ServoModel:
        metadata, state = _read(path)
        prior = metadata.get("prior")
        if prior is not None:  # trained on other components' crops: y is a fraction of any crop at its size (core/prior.py)
            if prior.get("crop_size_px") != crop.size_px:
                raise ModelError(f"{path}: a prior for {prior.get('crop_size_px')} px crops, the recipe cuts {crop.size_px} px; "
                                 "servoing with the prior stays off")
        elif metadata.get("crop") != crop.as_dict():
            raise ModelError(
                f"{path}: trained on crops {metadata.get('crop')}, the recipe asks for {crop.as_dict()}; "
                "retrain with `cell train` (servoing stays off)"
            )
        elif metadata.get("recipe_hash") != recipe_hash:
            logger.warning("%s: trained for another version of the recipe; using it, retrain if the part changed", path)
        torch.set_num_threads(threads)
        return cls(_network(path, metadata, state), metadata, path)

    @classmethod
    def load_unchecked(cls, path: Path) -> ServoModel:
        """For exporting the model a training just wrote (no recipe to check it against)."""
        metadata, state = _read(path)
        return cls(_network(path, metadata, state), metadata, path)

    @property
    def network(self) -> torch.nn.Module:
        return self._model

    @property
    def y_scale(self) -> float:
        return float(self.metadata["y_scale"])

    def predict(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
        """Normalized errors y for all crops in one batched forward pass."""
        started = time.perf_counter()
        batch = torch.from_numpy(np.ascontiguousarray(np.stack(crops)))
        with torch.inference_mode():
            x = to_input(batch, self.metadata.get("input_px")).to(self.device).contiguous(memory_format=torch.channels_last)
            y = self._model(x).squeeze(1).double().cpu().numpy() * self.y_scale
        self.last_inference_s = time.perf_counter() - started
        return y


def _read(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        return checkpoint["metadata"], checkpoint["state_dict"]
    except Exception as exc:  # torch raises many types for a truncated or foreign file
        raise ModelError(f"{path}: not a readable servocell model ({type(exc).__name__}: {exc})") from None


def _network(path: Path, metadata: dict[str, Any], state: dict[str, Any]) -> torch.nn.Module:
    try:
        model = build_regressor(metadata["architecture"], "none", int(metadata.get("ensemble_members", 1)), metadata.get("input_px"))
        model.load_state_dict(state)
    except (KeyError, RuntimeError) as exc:
        raise ModelError(f"{path}: weights do not fit {metadata.get('architecture')} ({exc})") from None
    return model
