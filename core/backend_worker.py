"""Runs backend calls on one dedicated thread, so that leaves submit work and poll for it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from core.backend import CellBackend

T = TypeVar("T")


class BackendWorker:
    """Owns the backend; every call to it happens on the worker thread, one at a time."""

    def __init__(self, backend: CellBackend) -> None:
        self.backend = backend
        self._executor: ThreadPoolExecutor | None = None
        self._activity = threading.Event()

    def start(self) -> None:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cell-backend")

    def submit(self, job: Callable[[CellBackend], T]) -> Future[T]:
        if self._executor is None:
            raise RuntimeError("BackendWorker.start() has not been called")
        self._activity.clear()
        future = self._executor.submit(job, self.backend)
        future.add_done_callback(lambda _: self._activity.set())
        return future

    def call(self, job: Callable[[CellBackend], T], timeout_s: float | None = None) -> T:
        """Blocking call, for set-up and shut-down only (never from a leaf's update)."""
        return self.submit(job).result(timeout=timeout_s)

    def wait_for_activity(self, timeout_s: float) -> None:
        """Sleep until a submitted job finishes or the timeout passes."""
        self._activity.wait(timeout_s)
        self._activity.clear()

    def shutdown(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
