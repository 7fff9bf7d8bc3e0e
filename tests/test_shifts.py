"""Shift scenarios change what the cameras see, from the configured grasp on, unannounced."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from core.cameras import window_around
from core.cell_config import load_cell_config
from tests.sim_helpers import sim_backend


def frames_around_grasps(cell_path: Path, grasps: int) -> list[dict[str, np.ndarray]]:
    backend, _, plan = sim_backend("led", cell_path=cell_path, seed=3)
    cell = load_cell_config(cell_path)
    windows = {camera.name: window_around(camera, plan.hole) for camera in cell.cameras}
    backend.connect()
    seen = []
    try:
        for _ in range(grasps):
            backend.move_linear(plan.feeder_pick)
            while not backend.gripper_close():  # a misfeed: grasp again
                pass
            backend.move_linear(plan.hover)
            seen.append({name: frame.image for name, frame in backend.capture(windows).items()})
            backend.gripper_open()
    finally:
        backend.disconnect()
    return seen


def changed(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a.astype(int) - b.astype(int)).sum(axis=-1) > 40).mean())


@pytest.mark.parametrize("kind", ["camera_moved", "lighting", "supplier_change"])
@pytest.mark.slow
def test_a_shift_changes_the_images_from_its_grasp_on(write_cell: Callable[..., Path], kind: str) -> None:
    shifts = {"backend": {"shifts": [{"kind": kind, "after_grasps": 2, "camera": "cam_left"}]}}
    plain, shifted = frames_around_grasps(write_cell(), 3), frames_around_grasps(write_cell(shifts, "shifted.yaml"), 3)
    for before, after in zip(plain[:2], shifted[:2], strict=True):
        assert changed(before["cam_left"], after["cam_left"]) < 0.01, "nothing changes before the shift"
    assert changed(plain[2]["cam_left"], shifted[2]["cam_left"]) > 0.02
    if kind == "camera_moved":
        assert changed(plain[2]["cam_right"], shifted[2]["cam_right"]) < 0.01, "only the named camera moved"
