"""A torchvision ResNet whose final layer is a two-layer MLP regressing the normalized error y."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from torch import nn
from torch.nn import functional

from core.errors import ModelError

Architecture = Literal["resnet18", "resnet50", "smallcnn", "keypoints"]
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


def _small_cnn() -> nn.Module:
    """Four stride-2 stages of two 3x3 convolutions (16 to 128 channels) for crops of 32 to 128 px,
    pooled to 4x4 so that where things are in the crop survives into the head: a sixth of
    resnet18's arithmetic at 128 px."""

    def stage(c_in: int, c_out: int) -> list[nn.Module]:
        return [
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
        ]

    return nn.Sequential(
        *stage(3, 16), *stage(16, 32), *stage(32, 64), *stage(64, 128),
        nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(128 * 16, 128), nn.ReLU(inplace=True), nn.Linear(128, 1),
    )


class SpatialSoftmax(nn.Module):
    """Each feature map's expected image position under a softmax over its pixels (Levine et al.,
    "End-to-End Training of Deep Visuomotor Policies", 2016): (N, C, H, W) -> (N, 2C) in [-1, 1]."""

    def __init__(self, height: int, width: int) -> None:
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1.0, 1.0, height), torch.linspace(-1.0, 1.0, width), indexing="ij")
        self.grid: torch.Tensor
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1), persistent=False)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n, c = features.shape[:2]
        weights = torch.softmax(features.reshape(n, c, -1) / self.log_temperature.exp(), dim=-1)
        return (weights @ self.grid).reshape(n, 2 * c)


class _KeypointNet(nn.Module):
    """Where things are, not how they look: convolutions at a quarter and an eighth of the input,
    the coarse features upsampled onto the fine ones, 16 keypoint maps whose expected positions
    (`SpatialSoftmax`) alone reach the head. A lamp or a board's print changes how pins and holes
    look; their positions in the crop, which is what the label measures, it does not."""

    def __init__(self, input_px: int, keypoints: int = 16) -> None:
        super().__init__()

        def conv(c_in: int, c_out: int, stride: int = 1) -> list[nn.Module]:
            return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]

        self.fine = nn.Sequential(*conv(3, 16), *conv(16, 32, 2), *conv(32, 32), *conv(32, 32, 2))
        self.coarse = nn.Sequential(*conv(32, 64, 2), *conv(64, 64))
        self.maps = nn.Conv2d(32 + 64, keypoints, 1)
        side = (input_px + 3) // 4
        self.softmax = SpatialSoftmax(side, side)
        self.head = nn.Sequential(nn.Linear(2 * keypoints, 64), nn.ReLU(inplace=True), nn.Linear(64, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fine = self.fine(x)
        coarse = functional.interpolate(self.coarse(fine), size=fine.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(self.softmax(self.maps(torch.cat([fine, coarse], dim=1))))


class Ensemble(nn.Module):
    """Networks trained apart on the same data, served as one: the mean of their outputs."""

    def __init__(self, members: list[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([member(x) for member in self.members]).mean(dim=0)


def build_regressor(
    architecture: Architecture = "resnet18", weights: Weights = "none", members: int = 1, input_px: int | None = None,
) -> nn.Module:
    """One network, or with `members` > 1 an `Ensemble` of that many; `input_px` sizes a keypoint network's maps."""
    if members > 1:
        return Ensemble([build_regressor(architecture, weights, 1, input_px) for _ in range(members)])
    from torchvision import models

    if architecture == "keypoints":
        if weights != "none" or input_px is None:
            raise ModelError("keypoints has no pretrained weights and needs training.input_px: set weights: none and an input size")
        return _KeypointNet(input_px)

    if architecture == "smallcnn":
        if weights != "none":
            raise ModelError("smallcnn has no pretrained weights: set training.weights: none")
        return _small_cnn()
    constructors = {"resnet18": models.resnet18, "resnet50": models.resnet50}
    if architecture not in constructors:
        raise ModelError(f"unknown architecture '{architecture}' (known: {', '.join(constructors)})")
    model = constructors[architecture](weights=None)
    if weights == "imagenet":
        model.load_state_dict(_imagenet_state(architecture))
    features = model.fc.in_features
    model.fc = nn.Sequential(nn.Linear(features, 128), nn.ReLU(inplace=True), nn.Linear(128, 1))
    return model


def to_input(batch_uint8: torch.Tensor, input_px: int | None = None) -> torch.Tensor:
    """(N, H, W, 3) uint8 RGB -> normalized (N, 3, input_px, input_px) float. The label y is a
    fraction of the crop's width, so a crop scaled down to the network's input keeps it."""
    x = batch_uint8.permute(0, 3, 1, 2).float().div_(255.0)
    if input_px is not None and input_px != x.shape[-1]:
        x = functional.interpolate(x, size=(input_px, input_px), mode="area")
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def compute_device(cuda_available: bool | None = None) -> torch.device:
    """The GPU when this machine has one, else the CPU."""
    available = torch.cuda.is_available() if cuda_available is None else cuda_available
    return torch.device("cuda" if available else "cpu")
