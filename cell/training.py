"""Background training in its own process, polled without blocking."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

from core.training import METRICS, TrainConfig, TrainingOutcome

logger = logging.getLogger(__name__)


class TrainingSupervisor:
    """Starts `python -m models.train` for one component and reports when it ends (a `core.training.Trainer`).

    Owned by the cycle runner, not by a leaf: training outlives the cycles it runs beside."""

    def __init__(self, component_dir: Path) -> None:
        self._component_dir = component_dir
        self._process: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        self._model_dir: Path | None = None
        self.started_wall: float | None = None
        self._started_on_insertions = 0

    @property
    def running(self) -> bool:
        return self._process is not None

    @property
    def started_on_insertions(self) -> int:
        return self._started_on_insertions

    def start(self, config: TrainConfig, insertions: int) -> Path:
        if self._process is not None:
            raise RuntimeError("training is already running")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        model_dir = self._component_dir / "models" / f"{stamp}-n{insertions}"
        model_dir.mkdir(parents=True, exist_ok=True)
        self._log = (model_dir / "training.log").open("wb")
        command = [sys.executable, "-m", "models.train", "--dataset", str(self._component_dir / "dataset"),
                   "--out", str(model_dir), "--config", config.model_dump_json(), "--parent-pid", str(os.getpid())]
        self._process = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT)
        self._model_dir = model_dir
        self.started_wall = time.monotonic()
        self._started_on_insertions = insertions
        logger.info("training started on %d insertions: %s", insertions, model_dir)
        return model_dir

    def poll(self) -> TrainingOutcome | None:
        """None while training runs; the outcome once, when it has ended."""
        if self._process is None or self._process.poll() is None:
            return None
        code = self._process.returncode
        assert self._model_dir is not None and self._log is not None
        self._log.close()
        model_dir, self._process, self._model_dir = self._model_dir, None, None
        log_tail = (model_dir / "training.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-3:]
        if code != 0:
            return TrainingOutcome(False, model_dir, None, f"training exited with code {code}: {' | '.join(log_tail)}")
        try:
            metrics = json.loads((model_dir / METRICS).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            return TrainingOutcome(False, model_dir, None, f"training finished without readable metrics ({exc})")
        return TrainingOutcome(True, model_dir, metrics, f"validation RMSE {metrics['val_rmse_mm']:.4f} mm")

    def stop(self) -> None:
        if self._process is not None:
            self._process.terminate()
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
            if self._log is not None:
                self._log.close()
            self._process = None
