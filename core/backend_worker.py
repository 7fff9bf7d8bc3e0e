"""Runs backend calls on one dedicated thread, so that leaves submit work and poll for it."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from core.backend import CellBackend

T = TypeVar("T")


class BackendWorker:
    """Owns the backend; every call to it happens on the worker thread, one at a time.

    The controller's own time between two jobs (ticking the tree, deciding, writing records) is
    dead time for the arm: each job first charges the wall time since the previous one finished to
    the backend's clock (`account_compute`; a real cell's clock runs by itself), less the time the
    caller spent in `pause()` on purpose."""

    def __init__(self, backend: CellBackend) -> None:
        self.backend = backend
        self._executor: ThreadPoolExecutor | None = None
        self._activity = threading.Event()
        self._idle_since: float | None = None
        self._paused_s = 0.0
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cell-backend")

    def _run(self, job: Callable[[CellBackend], T]) -> T:
        with self._lock:
            idle_since, paused, self._paused_s = self._idle_since, self._paused_s, 0.0
        if idle_since is not None:
            self.backend.account_compute(max(0.0, time.monotonic() - idle_since - paused))
        try:
            return job(self.backend)
        finally:
            with self._lock:
                self._idle_since = time.monotonic()

    def submit(self, job: Callable[[CellBackend], T]) -> Future[T]:
        if self._executor is None:
            raise RuntimeError("BackendWorker.start() has not been called")
        self._activity.clear()
        future = self._executor.submit(self._run, job)
        future.add_done_callback(lambda _: self._activity.set())
        return future

    def call(self, job: Callable[[CellBackend], T], timeout_s: float | None = None) -> T:
        """Blocking call, for set-up and shut-down only (never from a leaf's update)."""
        return self.submit(job).result(timeout=timeout_s)

    def wait_for_activity(self, timeout_s: float) -> None:
        """Sleep until a submitted job finishes or the timeout passes."""
        self._activity.wait(timeout_s)
        self._activity.clear()

    def pause(self, seconds: float) -> None:
        """Sleep on purpose (a simulated cell waiting for the wall clock): not charged as controller time."""
        time.sleep(seconds)
        with self._lock:
            self._paused_s += seconds

    def shutdown(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
