"""A servo model exported to ONNX and run on ONNX Runtime (the `onnx` extra). On this project's
2-core CPU ONNX Runtime ran both crops of an iteration 2-3.5 ms faster on average than torch with
the same y to 4e-8 (`cell-bench inference`), so where the extra is installed each training
also writes `model.onnx` beside `model.pt`, and a CPU cell serves with it once it has checked that
it predicts what torch predicts; without the extra, or on CUDA, torch serves. The preprocessing
(scaling to the network's input, normalisation) stays in torch so that both see the same tensor."""

from __future__ import annotations

import copy
import importlib.util
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from core.errors import ModelError
from core.workspace import write_atomic
from models.inference import ServoModel
from models.regressor import to_input

logger = logging.getLogger(__name__)


def export_onnx(model: ServoModel, path: Path, crop_px: int) -> Path:
    """Write the network (batch of any size, one crop size) as ONNX; raises ModelError with what to
    install when the exporter is missing."""
    try:
        import onnxscript  # noqa: F401  (torch's dynamo exporter needs it)
    except ImportError:
        raise ModelError("exporting to ONNX needs the onnx extra: pip install -e '.[onnx]'") from None
    network = copy.deepcopy(model.network).to("cpu").to(memory_format=torch.contiguous_format)
    input_px = model.metadata.get("input_px") or crop_px
    example = torch.zeros(2, 3, input_px, input_px)
    path.parent.mkdir(parents=True, exist_ok=True)
    program = torch.onnx.export(network, (example,), dynamo=True, dynamic_shapes=({0: torch.export.Dim("batch", min=1, max=16)},))
    if program is None:
        raise ModelError(f"{path}: the ONNX exporter returned nothing")
    write_atomic(path, lambda tmp: program.save(str(tmp)))  # a loader never sees half a file
    return path


def onnx_available() -> bool:
    return importlib.util.find_spec("onnxruntime") is not None and importlib.util.find_spec("onnxscript") is not None


def export_beside(checkpoint: Path) -> str | None:
    """After a training: `model.onnx` next to the checkpoint when the onnx extra is installed (the
    path written, or None). A failed export leaves the cell serving with torch and says why."""
    if not onnx_available():
        return None
    try:
        model = ServoModel.load_unchecked(checkpoint)
        return str(export_onnx(model, checkpoint.with_suffix(".onnx"), int(model.metadata["crop"]["size_px"])))
    except (ModelError, RuntimeError, ValueError) as exc:
        logger.warning("%s: no ONNX export (%s); the model is served by torch", checkpoint, exc)
        return None


def serve_with_onnx(model: ServoModel, probe_rng: np.random.Generator, tolerance_y: float = 1e-4) -> OnnxServoModel | None:
    """The model's ONNX twin when it exists beside it, the extra is installed, the model runs on the
    CPU and both predict the same y (within `tolerance_y`) for a probe batch; else None."""
    path = model.path.with_suffix(".onnx")
    if model.device.type != "cpu" or not path.is_file() or not onnx_available():
        return None
    twin = OnnxServoModel(path, model.metadata)
    size = int(model.metadata["crop"]["size_px"])
    probe = [probe_rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for _ in range(2)]
    difference = float(np.max(np.abs(model.predict(probe) - twin.predict(probe))))
    if difference > tolerance_y:
        logger.warning("%s: predicts y up to %.2g away from torch's; serving with torch", path, difference)
        return None
    return twin


class OnnxServoModel:
    """The same predictions as `ServoModel`, with the network run by ONNX Runtime."""

    def __init__(self, path: Path, metadata: dict[str, Any], threads: int = 2) -> None:
        try:
            import onnxruntime
        except ImportError:
            raise ModelError("running an ONNX model needs the onnx extra: pip install -e '.[onnx]'") from None
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        self._session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self._input = self._session.get_inputs()[0].name
        self.metadata = metadata
        self.path = path
        self.last_inference_s = 0.0

    def predict(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
        started = time.perf_counter()
        batch = torch.from_numpy(np.ascontiguousarray(np.stack(crops)))
        x = to_input(batch, self.metadata.get("input_px")).numpy()
        (y,) = self._session.run(None, {self._input: x})
        self.last_inference_s = time.perf_counter() - started
        return np.asarray(y, dtype=np.float64).reshape(-1) * float(self.metadata["y_scale"])
