"""The simulator's own work yields the CPU to the controller's (and to a training): it runs on a thread
of lower priority, and so do the CPU renderer's threads, which inherit it."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from core.backend import PixelWindow
from core.cell_config import load_cell_config
from sim.yielding import YieldingWorker
from tests.conftest import SIM_CELL
from tests.sim_helpers import sim_backend

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread priorities are Linux's")


def _own_nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, 0)  # on Linux: the calling thread's


def test_a_job_runs_nicer_than_its_caller_and_its_error_reaches_the_caller() -> None:
    caller = _own_nice()
    worker = YieldingWorker(5)
    try:
        assert worker.run(_own_nice) == min(19, caller + 5)
        assert _own_nice() == caller

        def broken() -> None:
            raise ValueError("render failed")

        with pytest.raises(ValueError, match="render failed"):
            worker.run(broken)
        assert worker.run(lambda: 7) == 7, "an error does not end the worker"
    finally:
        worker.close()


def _thread_nices(name: str) -> list[int]:
    """The nice value of each of this process's threads called `name` (field 19 of /proc's stat)."""
    values = []
    for task in Path("/proc/self/task").iterdir():
        stat = (task / "stat").read_text()
        if stat[stat.index("(") + 1 : stat.rindex(")")] == name:
            values.append(int(stat[stat.rindex(")") + 2 :].split()[16]))
    return values


@pytest.mark.slow
def test_the_renderers_threads_run_at_the_simulators_priority_and_the_caller_at_its_own() -> None:
    caller = _own_nice()
    backend, _, plan = sim_backend("led")
    backend.connect()
    try:
        backend.move_linear(plan.hover)
        frames = backend.capture({camera.name: PixelWindow(0, 0, 64, 64) for camera in load_cell_config(SIM_CELL).cameras})
        assert all(frame.image.any() for frame in frames.values())
        renderer = _thread_nices("llvmpipe-0")
        if not renderer:
            pytest.skip("the Vulkan driver here is not Mesa's CPU renderer")
        assert set(renderer) == {min(19, caller + 10)}
        assert _own_nice() == caller
    finally:
        backend.disconnect()

