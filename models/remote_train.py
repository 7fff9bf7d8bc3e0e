"""One training where the dataset is not on the local disk: in and out as bytes (a Ray task's body).

Nothing here imports Ray: the executor wraps `train_packed` as a task, and the model is exported
to ONNX on the cell's side, where it is served."""

from __future__ import annotations

import json
import socket
import tempfile
from pathlib import Path
from typing import Any

from core.packing import pack_directory, unpack_directory
from core.training import TrainConfig
from core.workspace import DATASET_DIR
from models.regressor import compute_device
from models.train import train


def train_packed(dataset: bytes, config_json: str, init_checkpoint: bytes | None = None) -> dict[str, Any]:
    """Train on a packed dataset (and the checkpoint `config.init_from` or `config.extend_from`
    names, as bytes, for a warm start or an extension); the packed model directory (model.pt, metrics.json) and where it ran."""
    config = TrainConfig.model_validate_json(config_json)
    with tempfile.TemporaryDirectory(prefix="servocell-training-") as scratch:
        root = Path(scratch)
        unpack_directory(dataset, root / DATASET_DIR)
        init_path = None
        if init_checkpoint is not None:
            init_path = root / "init.pt"
            init_path.write_bytes(init_checkpoint)
        train(root / DATASET_DIR, root / "model", config, report=lambda entry: print(json.dumps(entry), flush=True),
              init_checkpoint=init_path)
        return {"model": pack_directory(root / "model"), "host": socket.gethostname(), "device": compute_device().type}
