"""Rendering with the real SAPIEN scene on the CPU (lavapipe)."""

from __future__ import annotations

import numpy as np
import pytest

from core.cameras import window_around
from core.cell_config import load_cell_config
from core.geometry import MM
from tests.conftest import SIM_CELL
from tests.sim_helpers import sim_backend


@pytest.fixture(scope="module")
def led_cell():
    backend, recipe, plan = sim_backend("led", seed=1)
    backend.connect()
    backend.move_linear(plan.feeder_pick)
    assert backend.gripper_close()
    backend.move_linear(plan.hover)
    cell = load_cell_config(SIM_CELL)
    windows = {camera.name: window_around(camera, plan.hole) for camera in cell.cameras}
    yield backend, plan, windows
    backend.disconnect()


def _changed_pixels(a: np.ndarray, b: np.ndarray) -> int:
    return int((np.abs(a.astype(int) - b.astype(int)).sum(axis=-1) > 30).sum())


@pytest.mark.slow
def test_frames_show_board_pads_holes_and_pins(led_cell) -> None:
    backend, _, windows = led_cell
    frames = backend.capture(windows)
    assert set(frames) == {"cam_left", "cam_right"}
    for frame in frames.values():
        image = frame.image
        assert image.shape == (320, 320, 3) and image.dtype == np.uint8
        r, g, b = (image[..., i].astype(int) for i in range(3))
        board = (g > r + 40) & (g > b + 20)
        copper = (r > g + 20) & (g > b + 20) & (r > 120)
        hole = (r < 70) & (g < 70) & (b < 70)
        tin = (np.abs(r - g) < 12) & (np.abs(g - b) < 12) & (r > 100)
        assert board.mean() > 0.2, "the PCB fills much of the window"
        assert copper.sum() > 100, "copper pads are visible"
        assert hole.sum() > 30, "the drilled holes are visible"
        assert tin.sum() > 300, "the pins are visible"


def test_a_tenth_of_a_millimetre_is_a_visible_change(led_cell) -> None:
    backend, plan, windows = led_cell
    before = backend.capture(windows)
    repeat = backend.capture(windows)
    for name in before:
        # lighting flickers by ~1 % between exposures; the geometry does not move
        assert _changed_pixels(before[name].image, repeat[name].image) < 50
    a, _ = plan.basis
    backend.move_linear(plan.hover.with_position(plan.hover.position + 0.1 * MM * a), fine=True)
    moved = backend.capture(windows)
    backend.move_linear(plan.hover, fine=True)
    for name in before:
        assert _changed_pixels(before[name].image, moved[name].image) > 200, name
