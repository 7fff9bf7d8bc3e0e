"""A torchvision ResNet whose final layer is a two-layer MLP regressing the normalized error y."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from torch import nn

from core.errors import ModelError

Architecture = Literal["resnet18", "resnet50"]
Weights = Literal["none", "imagenet"]

# Labels are fractions of the crop width (|y| <~ 0.3); the network regresses y / Y_SCALE.
Y_SCALE = 0.1
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _imagenet_state(architecture: Architecture) -> dict[str, torch.Tensor]:
    from torchvision import models

    weights = {"resnet18": models.ResNet18_Weights.IMAGENET1K_V1, "resnet50": models.ResNet50_Weights.IMAGENET1K_V2}[architecture]
    filename = Path(weights.url).name
    cached = Path(torch.hub.get_dir()) / "checkpoints" / filename
    if not cached.is_file():
        raise ModelError(
            f"ImageNet weights for {architecture} are not on this machine (expected {cached}); "
            "set training.weights: none in the recipe, or copy that file there"
        )
    return torch.load(cached, map_location="cpu", weights_only=True)


def build_regressor(architecture: Architecture = "resnet18", weights: Weights = "none") -> nn.Module:
    from torchvision import models

    constructors = {"resnet18": models.resnet18, "resnet50": models.resnet50}
    if architecture not in constructors:
        raise ModelError(f"unknown architecture '{architecture}' (known: {', '.join(constructors)})")
    model = constructors[architecture](weights=None)
    if weights == "imagenet":
        model.load_state_dict(_imagenet_state(architecture))
    features = model.fc.in_features
    model.fc = nn.Sequential(nn.Linear(features, 128), nn.ReLU(inplace=True), nn.Linear(128, 1))
    return model


def to_input(batch_uint8: torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) uint8 RGB -> normalized (N, 3, H, W) float."""
    x = batch_uint8.permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std
