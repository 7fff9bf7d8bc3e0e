"""What the tree asks of a learned model: crops in, normalized scalar errors out (no torch here)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from core.recipe import Recipe


class Predictor(Protocol):
    """A loaded servoing model."""

    path: Path
    metadata: dict[str, Any]

    def predict(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
        """Normalized errors y (one per crop) in one batched pass."""
        ...


class ModelLoader(Protocol):
    """Loads a checkpoint for a recipe, refusing one that does not fit it (raises ModelError)."""

    def __call__(self, checkpoint: Path, recipe: Recipe) -> Predictor: ...
