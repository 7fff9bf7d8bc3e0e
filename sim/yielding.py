"""The simulator's own work (rendering, the lens and the sensor, printing a board) on a thread of lower
priority than the controller's: on a shared CPU a training then comes before the simulated world,
which a real cell would not have to compute at all."""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import ParamSpec, TypeVar

T = TypeVar("T")
P = ParamSpec("P")


def _lower_priority(nice: int) -> None:
    # Linux gives each thread its own nice value, and the threads a thread starts (the CPU renderer's
    # own, created with the first scene) inherit it.
    if nice > 0 and sys.platform.startswith("linux"):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice))


class YieldingWorker:
    """One thread, `nice` steps nicer than the one that starts it; `run` waits for the job's result."""

    def __init__(self, nice: int) -> None:
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sim-world", initializer=_lower_priority,
                                            initargs=(nice,))

    def run(self, job: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
        return self._executor.submit(job, *args, **kwargs).result()

    def close(self) -> None:
        self._executor.shutdown(wait=True)
