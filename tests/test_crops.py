"""Crops map the nominal hole to the centre, the insertion direction down and `span` to the width."""

from __future__ import annotations

import numpy as np
import pytest

from core.backend import Frame, PixelWindow
from core.cameras import project, window_around
from core.cell_config import load_cell_config
from core.crops import crop_geometry, cut_crop
from core.geometry import MM
from tests.conftest import SIM_CELL

HOLE = np.array([0.4, 0.018, 0.02])
DOWN = np.array([0.0, 0.0, -1.0])


def dot_frame(camera, point: np.ndarray) -> Frame:
    """A black sensor window with one bright dot where `point` projects."""
    window = window_around(camera, HOLE)
    image = np.zeros((window.height, window.width, 3), dtype=np.uint8)
    (u, v), _ = project(camera, point)
    x, y = int(round(u - window.x0)), int(round(v - window.y0))
    image[y - 2 : y + 3, x - 2 : x + 3] = 255
    return Frame(camera.name, image, PixelWindow(window.x0, window.y0, window.width, window.height), 0.0)


def dot_position(crop: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(crop[..., 0] > 60)
    weights = crop[ys, xs, 0].astype(float)
    return np.array([np.average(xs, weights=weights), np.average(ys, weights=weights)])


@pytest.mark.parametrize("camera_index", [0, 1])
def test_crop_geometry(camera_index: int) -> None:
    camera = load_cell_config(SIM_CELL).cameras[camera_index]
    size, span = 128, 5.0 * MM
    geometry = crop_geometry(camera, HOLE, DOWN, size, span)
    assert geometry.focal_px == pytest.approx(size * geometry.depth_m / span)
    centre = dot_position(cut_crop(dot_frame(camera, HOLE), camera, geometry))
    assert np.allclose(centre, [size / 2, size / 2], atol=1.0)
    # a shift of span/4 along the error direction u moves the dot a quarter crop to the right
    right = dot_position(cut_crop(dot_frame(camera, HOLE + geometry.error_direction * span / 4), camera, geometry))
    assert right[0] - centre[0] == pytest.approx(size / 4, abs=1.5)
    assert abs(right[1] - centre[1]) < 1.5
    # along the insertion direction (down into the board): down the crop
    below = dot_position(cut_crop(dot_frame(camera, HOLE + DOWN * 1.0 * MM), camera, geometry))
    assert below[1] > centre[1] + 5 and abs(below[0] - centre[0]) < 1.5


@pytest.mark.parametrize("span_mm", [6.0, 14.0])
def test_the_readout_window_holds_the_whole_crop(span_mm: float) -> None:
    """A crop wider than the camera's window_px gets a wider window, never a cut one."""
    from core.cameras import WINDOW_MARGIN_PX
    from core.crops import crop_corners, crop_window

    for camera in load_cell_config(SIM_CELL).cameras:
        geometry = crop_geometry(camera, HOLE, DOWN, 128, span_mm * MM)
        window = crop_window(camera, HOLE, geometry)
        corners = np.array([project(camera, corner)[0] for corner in crop_corners(camera, HOLE, geometry)])
        assert corners[:, 0].min() >= window.x0 + WINDOW_MARGIN_PX and corners[:, 0].max() <= window.x0 + window.width - WINDOW_MARGIN_PX
        assert corners[:, 1].min() >= window.y0 + WINDOW_MARGIN_PX and corners[:, 1].max() <= window.y0 + window.height - WINDOW_MARGIN_PX
        # the crop's corners lie span/sqrt(2) from the hole, about 32 px per mm from here
        if span_mm * 32 < camera.window_px - 2 * WINDOW_MARGIN_PX:
            assert window.width == camera.window_px, "a crop that fits keeps the configured window"
        else:
            assert window.width > camera.window_px


def test_crops_centred_on_a_pin_look_at_its_hole_and_keep_apart_from_the_origins_data() -> None:
    from core.crops import servo_views
    from core.dataset import CropParameters
    from core.feasibility import check_recipe_in_cell
    from core.plan import plan_for
    from core.recipe import load_recipe
    from tests.conftest import COMPONENTS

    cell = load_cell_config(SIM_CELL)
    shipped = load_recipe(COMPONENTS / "ph.yaml")
    header = shipped.model_copy(update={"servo": shipped.servo.model_copy(update={"crop_pin": None})})
    end = shipped.model_copy(update={"servo": shipped.servo.model_copy(update={"crop_pin": 5})})
    plan = plan_for(header, cell)
    middle, at_end = servo_views(cell, header, plan), servo_views(cell, end, plan)
    np.testing.assert_allclose(middle.centre, plan.hole)
    expected = plan.hole + plan.pin_offsets[5][0] * plan.basis[0] + plan.pin_offsets[5][1] * plan.basis[1]
    np.testing.assert_allclose(at_end.centre, expected)
    assert abs(float(np.linalg.norm(at_end.centre - plan.hole)) / MM - 6.35) < 1e-6  # the header's last pin
    from core.crops import crop_corners

    for name, camera in at_end.cameras.items():
        window = at_end.windows[name]
        for point in [at_end.centre, *crop_corners(camera, at_end.centre, at_end.crops[name])]:
            (u, v), _ = project(camera, point)
            assert window.x0 <= u < window.x0 + window.width and window.y0 <= v < window.y0 + window.height
        assert at_end.windows[name] != middle.windows[name]
    assert CropParameters.of(header).as_dict() == {"size_px": 128, "span_mm": 6.0}  # what datasets recorded before
    assert CropParameters.of(end).as_dict() == {"size_px": 128, "span_mm": 6.0, "pin": 5}
    assert header.appearance_hash() != end.appearance_hash()
    assert check_recipe_in_cell(end, COMPONENTS / "ph.yaml", cell, SIM_CELL) == []
