"""A servo model exported to ONNX and run on ONNX Runtime (the `onnx` extra), for measuring it
against torch (`cell benchmark-inference`). The cell serves with torch unless this is faster with
equal outputs; the preprocessing (scaling to the network's input, normalisation) stays in torch so
that both see the same tensor."""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from core.errors import ModelError
from models.inference import ServoModel
from models.regressor import to_input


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
    program.save(str(path))
    return path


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
