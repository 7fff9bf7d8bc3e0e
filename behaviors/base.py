"""A leaf that runs one backend job off the tick thread and polls it (update never blocks)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from cell.backend import CellBackend
from cell.backend_worker import BackendWorker

logger = logging.getLogger(__name__)


class _Pending:
    """The job is still running."""


class _Failed:
    """The job raised; the leaf has recorded why."""


PENDING = _Pending()
FAILED = _Failed()


class BackendAction(py_trees.behaviour.Behaviour):
    """Subclasses give `job()` (runs on the backend thread) and `finish(result)` (on the tick)."""

    running_message = "in progress"

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._worker: BackendWorker | None = None
        self._future: Future[Any] | None = None
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(keys.FAILURE_REASON, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        worker = kwargs.get("worker")
        if not isinstance(worker, BackendWorker):
            raise RuntimeError(f"{self.name}: setup() needs worker=BackendWorker(...)")
        self._worker = worker

    def job(self) -> Callable[[CellBackend], Any]:
        raise NotImplementedError

    def finish(self, result: Any) -> Status:
        return Status.SUCCESS

    def initialise(self) -> None:
        if self._worker is None:
            raise RuntimeError(f"{self.name}: setup() was not called")
        self.feedback_message = self.running_message
        self._future = self._worker.submit(self.job())

    def poll_job(self) -> Any:
        """The finished job's result; PENDING while it runs; FAILED (reason recorded) if it raised
        or none was submitted."""
        if self._future is None:
            self.fail(f"{self.name}: no job was started (was setup() called?)")
            return FAILED
        if not self._future.done():
            return PENDING
        future, self._future = self._future, None
        try:
            return future.result()
        except Exception as exc:  # the backend's error becomes this leaf's failure, with its reason
            logger.error("%s failed: %s", self.name, exc)
            logger.debug("%s: traceback", self.name, exc_info=exc)
            self.fail(f"{self.name}: {type(exc).__name__}: {exc}")
            return FAILED

    def update(self) -> Status:
        result = self.poll_job()
        if result is PENDING:
            return Status.RUNNING
        if result is FAILED:
            return Status.FAILURE
        self.feedback_message = "done"
        return self.finish(result)

    def fail(self, reason: str) -> None:
        self.feedback_message = reason
        self.blackboard.set(keys.FAILURE_REASON, reason)

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and self._future is not None and not self._future.done():
            self._future.cancel()
            if self._worker is not None:
                self._worker.backend.stop()
        self._future = None
