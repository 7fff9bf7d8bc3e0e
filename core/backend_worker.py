"""Runs backend calls on one dedicated thread, so that leaves submit work and poll for it."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from core.backend import CellBackend, ClearsStop

T = TypeVar("T")
logger = logging.getLogger(__name__)

_left_behind: list[Any] = []


def leave_behind(thing: Any) -> None:
    """Record a thread or vendor object stuck in a call that never returned. Such a process must
    not run its normal finalisation (destructors would block on, or abort over, the same dead
    connection): see `left_behind()`."""
    _left_behind.append(thing)


def left_behind() -> bool:
    return bool(_left_behind)


class BackendWorker:
    """Owns the backend; every call to it happens on the worker thread, one at a time.

    The controller's own time between two jobs (ticking the tree, deciding, writing records) is
    dead time for the arm: each job first charges the wall time since the previous one finished to
    the backend's clock (`account_compute`; a real cell's clock runs by itself), less the time the
    caller spent in `pause()` on purpose.

    The thread is a daemon: a backend call wedged inside a vendor library can neither hang
    `shutdown()` (it waits a bounded time) nor keep the process from exiting. A stop requested
    while a job runs holds for the rest of that job (every later move in it is refused); the next
    job starts with it cleared (`ClearsStop`)."""

    def __init__(self, backend: CellBackend) -> None:
        self.backend = backend
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[[CellBackend], Any]] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._activity = threading.Event()
        self._idle_since: float | None = None
        self._paused_s = 0.0
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="cell-backend", daemon=True)
            self._thread.start()

    def _serve(self) -> None:
        while (item := self._jobs.get()) is not None:
            future, job = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                result = self._run(job)
            except BaseException as exc:  # delivered to whoever waits on the future
                future.set_exception(exc)
            else:
                future.set_result(result)

    def _run(self, job: Callable[[CellBackend], T]) -> T:
        if isinstance(self.backend, ClearsStop):
            self.backend.clear_stop()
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
        if self._thread is None:
            raise RuntimeError("BackendWorker.start() has not been called")
        self._activity.clear()
        future: Future[T] = Future()
        future.add_done_callback(lambda _: self._activity.set())
        self._jobs.put((future, job))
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

    def shutdown(self, timeout_s: float = 10.0) -> bool:
        """Cancel what is queued, let the running job end; False when it did not within `timeout_s`
        (then the thread is left behind: a daemon, it cannot keep the process alive)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return True
        while True:
            try:
                item = self._jobs.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[0].cancel()
        self._jobs.put(None)
        thread.join(timeout_s)
        if thread.is_alive():
            logger.error("the backend is still inside a call after %.0f s; leaving it behind", timeout_s)
            leave_behind(thread)
            return False
        return True
