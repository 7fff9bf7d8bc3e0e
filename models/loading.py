"""The one way to load a model for servoing a recipe: checked against the recipe's crops, served by
ONNX Runtime where its checked export exists, else by torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.dataset import CropParameters
from core.predictor import Predictor
from core.recipe import Recipe
from models.export import serve_with_onnx
from models.inference import ServoModel


def load_torch_for_recipe(checkpoint: Path, recipe: Recipe) -> ServoModel:
    """The model in torch, whatever else exists beside it (for measuring against it)."""
    return ServoModel.load(checkpoint, CropParameters.of(recipe), recipe.appearance_hash())


def load_for_recipe(checkpoint: Path, recipe: Recipe) -> Predictor:
    """The one way to load a model for servoing: its crops must be the recipe's, and a model trained
    for another version of the part is named in the log (`core.predictor.ModelLoader`). Served by
    ONNX Runtime where its checked export exists (models/export.py), else by torch."""
    model = load_torch_for_recipe(checkpoint, recipe)
    twin = serve_with_onnx(model, np.random.default_rng(0))
    return model if twin is None else twin
