"""MLflow as the cell's tracker and registry, on a thread of its own (a tracking server that is slow
or down never holds up a tick; it costs a warning and nothing else).

Each training is a run in the experiment (tags: cell, component, insertions), with the training's
configuration as parameters, its held-out and training error per epoch as metrics and the model
directory as artifacts. Each model the gate switches on becomes the next version of the
registered model `<cell>.<component>`, tagged with the stage and why it was trained, and the
alias (default `servo`) moves to it."""

from __future__ import annotations

import importlib.util
import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

from core.cell_config import Tracking
from core.errors import CellError
from core.tracking import Registration
from core.workspace import METRICS_FILE

logger = logging.getLogger(__name__)

T = TypeVar("T")


def registered_name(cell: str, component: str) -> str:
    return f"{cell}.{component}"


def _flat(prefix: str, value: Any, into: dict[str, str]) -> dict[str, str]:
    if isinstance(value, dict):
        for key, inner in value.items():
            _flat(f"{prefix}.{key}" if prefix else str(key), inner, into)
    else:
        into[prefix] = str(value)
    return into


TRACKER_THREAD = "mlflow"


def _not_from_the_tracker(record: logging.LogRecord) -> bool:
    """urllib3 warns on each retry of a tracking server that does not answer; the tracker says it once."""
    return record.threadName != TRACKER_THREAD


class _DaemonWorker:
    """One daemon thread that runs submitted calls in order (a thread pool's threads are joined at
    exit: a tracking server that does not answer would then hold the cell's process for minutes)."""

    def __init__(self, name: str) -> None:
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[[], Any]] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def submit(self, call: Callable[..., T], *args: Any) -> Future[T]:
        future: Future[T] = Future()
        self._jobs.put((future, lambda: call(*args)))
        return future

    def shutdown(self) -> None:
        self._jobs.put(None)

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            future, call = job
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(call())
            except BaseException as exc:  # handed to whoever reads the future
                future.set_exception(exc)


class MlflowTracker:
    """A `core.tracking.Tracker`; `mlflow` is imported on its thread, at its first job."""

    def __init__(self, settings: Tracking, cell_name: str) -> None:
        self._settings, self._cell = settings, cell_name
        self._pool = _DaemonWorker(TRACKER_THREAD)
        retries = logging.getLogger("urllib3.connectionpool")
        if _not_from_the_tracker not in retries.filters:
            retries.addFilter(_not_from_the_tracker)
        self._runs: dict[Path, Future[str]] = {}
        self._pending: list[tuple[str, Future[Registration]]] = []
        self._lock = threading.Lock()
        self._client: Any = None
        self._warned = False

    # -- called from the tick ----------------------------------------------------------------
    def training_finished(self, component: str, model_dir: Path, insertions: int) -> None:
        future = self._pool.submit(self._log_run, component, model_dir, insertions)
        future.add_done_callback(lambda done: self._report(done, f"{component}: the training in {model_dir.name} was not logged"))
        self._runs[model_dir] = future

    def switched_on(self, component: str, model_dir: Path, stage: str, reason: str, figures: dict[str, Any]) -> None:
        run = self._runs.get(model_dir)
        future = self._pool.submit(self._register, component, model_dir, run, stage, reason, figures)
        with self._lock:
            self._pending.append((component, future))

    def registrations(self, component: str) -> list[Registration]:
        done: list[Registration] = []
        with self._lock:
            keep = []
            for owner, future in self._pending:
                if owner != component or not future.done():
                    keep.append((owner, future))
                    continue
                error = future.exception()
                if error is None:
                    done.append(future.result())
                else:
                    self._warn(f"{component}: the model switched on was not registered ({type(error).__name__}: {error})")
            self._pending = keep
        return done

    def close(self, timeout_s: float) -> None:
        waiting = [future for _, future in self._pending] + list(self._runs.values())
        deadline = time.monotonic() + timeout_s
        for future in waiting:
            try:
                future.result(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                self._warn(f"MLflow at {self._settings.uri} did not answer within {timeout_s:.0f} s; "
                           "what was not logged by then is not tracked")
                break
            except Exception:  # noqa: BLE001  (each failure is reported by _report or registrations())
                continue
        self._pool.shutdown()

    # -- on the tracker's thread ---------------------------------------------------------------
    def _report(self, future: Future[Any], what: str) -> None:
        error = None if future.cancelled() else future.exception()
        if error is not None:
            self._warn(f"{what} ({type(error).__name__}: {error})")

    def _warn(self, message: str) -> None:
        if not self._warned:
            logger.warning("%s; the cell goes on untracked until MLflow answers again", message)
            self._warned = True
        else:
            logger.info("%s", message)

    def _mlflow(self) -> Any:
        if self._client is None:
            from mlflow import MlflowClient

            self._client = MlflowClient(tracking_uri=self._settings.uri,
                                        registry_uri=self._settings.registry_uri or self._settings.uri)
        return self._client

    def _experiment_id(self) -> str:
        client = self._mlflow()
        experiment = client.get_experiment_by_name(self._settings.experiment)
        if experiment is not None:
            return str(experiment.experiment_id)
        return str(client.create_experiment(self._settings.experiment, artifact_location=self._settings.artifact_location))

    def _log_run(self, component: str, model_dir: Path, insertions: int) -> str:
        from mlflow.entities import Metric, Param

        client = self._mlflow()
        metrics = json.loads((model_dir / METRICS_FILE).read_text(encoding="utf-8"))
        run = client.create_run(self._experiment_id(), run_name=f"{component}-{model_dir.name}", tags={
            "servocell.cell": self._cell, "servocell.component": component, "servocell.insertions": str(insertions),
            "servocell.model_dir": model_dir.name, "servocell.trained_on": str(metrics.get("trained_on")),
        })
        run_id = run.info.run_id
        params = _flat("", metrics.get("config", {}), {})
        params.update({"train_insertions": str(len(metrics.get("train_insertions", []))),
                       "validation_insertions_held_out": str(metrics.get("validation_insertions"))})
        config = metrics.get("config", {})
        span = float(config.get("crop", {}).get("span_mm", config.get("crop_span_mm", 1.0)))  # older metrics files: flat
        history = metrics.get("history", [])
        start_ms = int(run.info.start_time)
        series = []
        for entry in history:
            stamp, step = start_ms + int(1000 * float(entry.get("elapsed_s", 0.0))), int(entry["epoch"])
            series += [Metric("val_rmse_mm", float(entry["val_rmse_mm"]), stamp, step),
                       Metric("train_rmse_mm", float(entry["train_rmse_y"]) * span, stamp, step),
                       Metric("learning_rate", float(entry["learning_rate"]), stamp, step)]
        series.append(Metric("best_val_rmse_mm", float(metrics["val_rmse_mm"]), start_ms, int(metrics.get("best_epoch", 0))))
        for start in range(0, len(series), 900):  # MLflow takes up to 1000 metrics a batch
            client.log_batch(run_id, metrics=series[start:start + 900],
                             params=[Param(k, v[:500]) for k, v in params.items()] if start == 0 else [])
        client.log_artifacts(run_id, str(model_dir), artifact_path="model")
        client.set_terminated(run_id)
        return run_id

    def _register(self, component: str, model_dir: Path, run: Future[str] | None, stage: str, reason: str,
                  figures: dict[str, Any]) -> Registration:
        from mlflow.exceptions import MlflowException

        client = self._mlflow()
        if run is None:
            raise RuntimeError(f"{model_dir}: its training was never logged")
        run_id = run.result()
        name = registered_name(self._cell, component)
        try:
            client.get_registered_model(name)
        except MlflowException:
            client.create_registered_model(name, tags={"servocell.cell": self._cell, "servocell.component": component},
                                           description=f"servo models of {component} on cell {self._cell}")
        source = f"{client.get_run(run_id).info.artifact_uri}/model"
        tags = {"servocell.stage": stage, "servocell.reason": reason, "servocell.model_dir": model_dir.name,
                **{f"servocell.{key}": str(value) for key, value in figures.items() if key != "model_dir"}}
        version = client.create_model_version(name, source=source, run_id=run_id, tags=tags, description=reason)
        client.set_registered_model_alias(name, self._settings.alias, version.version)
        logger.info("%s: registered as %s version %s (@%s)", component, name, version.version, self._settings.alias)
        return Registration(component, model_dir, name, str(version.version), self._settings.alias)


def open_tracker(settings: Tracking | None, cell_name: str) -> MlflowTracker | None:
    """The cell config's tracker, or None where it names no tracking URI."""
    if settings is None:
        return None
    if importlib.util.find_spec("mlflow") is None:
        raise CellError(f"tracking.uri is {settings.uri} but MLflow is not installed: pip install -e '.[fleet]'")
    return MlflowTracker(settings, cell_name)
