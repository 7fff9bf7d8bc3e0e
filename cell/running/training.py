"""Background training in its own process, polled without blocking: on the controller, or as the
driver of a task on a Ray cluster (the cell's process imports neither torch's training nor Ray)."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

from core.cell_config import TrainingExecution
from core.process import stop_child
from core.training import DRIVER_ERROR, METRICS, TRAINING_FAILED, TrainConfig, TrainingOutcome
from core.workspace import DATASET_DIR, MODELS_DIR

logger = logging.getLogger(__name__)

CommandFor = Callable[[TrainingExecution, Path, Path], list[str]]


def _local_command(execution: TrainingExecution, dataset: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "models.train", "--dataset", str(dataset), "--out", str(out)]


def _ray_command(execution: TrainingExecution, dataset: Path, out: Path) -> list[str]:
    ray = execution.ray
    assert ray is not None  # the config's validator requires it
    return [sys.executable, "-m", "cell.fleet.ray_training", "--address", ray.address, "--gpus", str(ray.gpus),
            "--connect-timeout-s", str(ray.connect_timeout_s), "--dataset", str(dataset), "--out", str(out)]


TRAINING_EXECUTORS: dict[str, CommandFor] = {"local": _local_command, "ray": _ray_command}


def _driver_error(model_dir: Path) -> str | None:
    try:
        return str(json.loads((model_dir / DRIVER_ERROR).read_text(encoding="utf-8"))["error"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


class TrainingSupervisor:
    """Starts one component's training process and reports when it ends (a `core.training.Trainer`).

    Owned by the cycle runner, not by a leaf: training outlives the cycles it runs beside. Where the
    executor could not be reached, the next training waits `retry_after_s` (nothing to retry sooner)."""

    def __init__(self, component_dir: Path, execution: TrainingExecution | None = None) -> None:
        self._component_dir = component_dir
        self._execution = execution or TrainingExecution()
        self._retry_at: float | None = None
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
        model_dir = self._component_dir / MODELS_DIR / f"{stamp}-n{insertions}"
        model_dir.mkdir(parents=True, exist_ok=True)
        self._log = (model_dir / "training.log").open("wb")
        command = TRAINING_EXECUTORS[self._execution.executor](self._execution, self._component_dir / DATASET_DIR, model_dir)
        command += ["--config", config.model_dump_json(), "--parent-pid", str(os.getpid())]
        self._process = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT)
        self._model_dir = model_dir
        self.started_wall = time.monotonic()
        self._started_on_insertions = insertions
        logger.info("training started on %d insertions (%s): %s", insertions, self.executor_name, model_dir)
        return model_dir

    @property
    def executor_name(self) -> str:
        ray = self._execution.ray
        return f"Ray cluster at {ray.address}" if self._execution.executor == "ray" and ray is not None else "local"

    def unavailable(self) -> str | None:
        if self._retry_at is None or time.monotonic() >= self._retry_at:
            return None
        return f"{self.executor_name} unreachable; next try in {self._retry_at - time.monotonic():.0f} s"

    def poll(self) -> TrainingOutcome | None:
        """None while training runs; the outcome once, when it has ended."""
        if self._process is None or self._process.poll() is None:
            return None
        code = self._process.returncode
        assert self._model_dir is not None and self._log is not None
        self._log.close()
        model_dir, self._process, self._model_dir = self._model_dir, None, None
        log_tail = (model_dir / "training.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-3:]
        ray = self._execution.ray
        if ray is not None and self._execution.executor == "ray" and code not in (0, TRAINING_FAILED):
            self._retry_at = time.monotonic() + ray.retry_after_s
            reason = _driver_error(model_dir) or f"its driver exited with code {code}: {' | '.join(log_tail)}"
            return TrainingOutcome(False, model_dir, None, reason, executor_unavailable=True)
        self._retry_at = None
        if code != 0:
            reason = _driver_error(model_dir) or f"training exited with code {code}: {' | '.join(log_tail)}"
            return TrainingOutcome(False, model_dir, None, reason)
        try:
            metrics = json.loads((model_dir / METRICS).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            return TrainingOutcome(False, model_dir, None, f"training finished without readable metrics ({exc})")
        return TrainingOutcome(True, model_dir, metrics, f"validation RMSE {metrics['val_rmse_mm']:.4f} mm")

    def stop(self) -> None:
        if self._process is not None:
            stop_child(self._process)
            if self._log is not None:
                self._log.close()
            self._process = None
