"""The simulator's hidden truth: what varies per run and what belongs to the cell."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from core.cell_config import load_cell_config
from tests.conftest import SIM_CELL
from tests.sim_helpers import sim_backend


def camera_truth(cell_path: Path, seed: int) -> dict[str, np.ndarray]:
    backend, _, _ = sim_backend("led", cell_path, seed=seed)
    backend.connect()
    try:
        return {name: pose.as_matrix() for name, pose in backend._cameras.items()}
    finally:
        backend.disconnect()


def test_camera_errors_belong_to_the_cell_not_to_the_run(write_cell: Callable[..., Path]) -> None:
    first, second = camera_truth(SIM_CELL, seed=1), camera_truth(SIM_CELL, seed=2)
    calibrated = {c.name: c.extrinsics.cell_from_camera().as_matrix() for c in load_cell_config(SIM_CELL).cameras}
    for name in first:
        assert np.allclose(first[name], second[name])
        offset_mm = np.linalg.norm(first[name][:3, 3] - calibrated[name][:3, 3]) * 1e3
        assert 0.05 < offset_mm < 5.0, "the real camera sits off its calibration by about a millimetre"
    other_cell = camera_truth(write_cell({"backend": {"cell_seed": 5}}), seed=1)
    assert not np.allclose(other_cell["cam_left"], first["cam_left"])


def test_each_grasp_holds_the_part_differently() -> None:
    backend, _, plan = sim_backend("led", seed=3)
    backend.connect()
    offsets = []
    for _ in range(3):
        backend.move_linear(plan.feeder_pick)
        while not backend.gripper_close():
            pass
        offsets.append(backend.true_centered_tcp().copy())
        backend.gripper_open()
    assert len({tuple(np.round(o, 9)) for o in offsets}) == 3
