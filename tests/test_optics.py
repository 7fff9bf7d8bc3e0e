"""The lenses, the lamp's shadows and the board's print, rendered by the real SAPIEN scene: each seen in
the frames the controller gets, against the same world without it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cameras import window_around
from core.cell_config import Intrinsics, load_cell_config
from core.recipe import load_recipe
from sim.board_print import PRINT_PX_PER_MM, board_print
from sim.optics import BLUR_LEVELS_PX, Optics, blur_by_depth
from tests.conftest import COMPONENTS, sim_cell_copy
from tests.sim_helpers import sim_backend

PINHOLE = {"distortion": [0.0, 0.0, 0.0, 0.0, 0.0], "f_number": None, "shadows": False, "board_print": False}


def _frames(cell_path: Path, component: str = "led", seed: int = 3) -> dict[str, np.ndarray]:
    """The two windows around the hole with the part held above it (sensor noise off)."""
    backend, _, plan = sim_backend(component, cell_path=cell_path, seed=seed)
    backend.connect()
    try:
        backend.move_linear(plan.feeder_pick)
        assert backend.gripper_close()
        backend.move_linear(plan.hover)
        windows = {camera.name: window_around(camera, plan.hole) for camera in load_cell_config(cell_path).cameras}
        return {name: frame.image for name, frame in backend.capture(windows).items()}
    finally:
        backend.disconnect()


def _cell(tmp_path: Path, name: str, **optics: object) -> Path:
    return sim_cell_copy(tmp_path / f"{name}.yaml", {"backend": {"sensor": {"enabled": False}, "optics": {**PINHOLE, **optics}}})


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float64)


@pytest.mark.slow
def test_the_lens_distortion_moves_the_picture_where_opencv_projects_it(tmp_path: Path) -> None:
    k1 = -1.0  # a strong barrel: the pin header's holes lie 550-940 px from the image centres
    pinhole_cell = _cell(tmp_path, "pinhole")
    pinhole = _frames(pinhole_cell, "ph")
    distorted = _frames(_cell(tmp_path, "barrel", distortion=[k1, 0.0, 0.0, 0.0, 0.0]), "ph")
    _, _, plan = sim_backend("ph", cell_path=pinhole_cell, seed=3)
    for camera in load_cell_config(pinhole_cell).cameras:
        window, intrinsics = window_around(camera, plan.hole), camera.intrinsics
        before, after = (cv2.cvtColor(image[camera.name], cv2.COLOR_RGB2GRAY) for image in (pinhole, distorted))
        corners = cv2.goodFeaturesToTrack(before, 40, 0.05, 8).reshape(-1, 2)
        # OpenCV's forward model: where the lens puts what a pinhole camera shows at each corner
        pixels = corners + (window.x0, window.y0)
        rays = np.column_stack([(pixels[:, 0] - intrinsics.cx) / intrinsics.fx, (pixels[:, 1] - intrinsics.cy) / intrinsics.fy,
                                np.ones(len(pixels))])
        projected, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), intrinsics.matrix(), np.array([k1, 0.0, 0.0, 0.0, 0.0]))
        expected = projected.reshape(-1, 2) - (window.x0, window.y0)
        found, status, _ = cv2.calcOpticalFlowPyrLK(before, after, corners.astype(np.float32), None, winSize=(21, 21), maxLevel=3)
        tracked = status.ravel() == 1
        assert tracked.sum() >= 10, camera.name
        assert np.median(np.linalg.norm(expected - corners, axis=1)) > 1.0, "the test needs a shift worth measuring"
        error = np.linalg.norm(found.reshape(-1, 2)[tracked] - expected[tracked], axis=1)
        assert np.median(error) < 0.3 and np.percentile(error, 90) < 1.0, camera.name


@pytest.mark.slow
def test_the_aperture_blurs_what_lies_off_the_focal_plane(tmp_path: Path) -> None:
    def sharpness(frames: dict[str, np.ndarray]) -> float:
        return float(np.mean([cv2.Laplacian(_grey(image), cv2.CV_64F).var() for image in frames.values()]))

    pinhole = sharpness(_frames(_cell(tmp_path, "pinhole")))
    f8 = sharpness(_frames(_cell(tmp_path, "f8", f_number=8.0)))
    f2 = sharpness(_frames(_cell(tmp_path, "f2", f_number=2.0)))
    assert pinhole > f8 > f2
    assert f2 < 0.5 * pinhole


def test_the_blur_grows_with_the_distance_from_focus_and_holds_the_diffraction_floor() -> None:
    optics = Optics(f_number=8.0)
    intrinsics = Intrinsics(width=2448, height=2048, fx=8000.0, fy=8000.0, cx=1224.0, cy=1024.0)
    depths = np.array([0.25, 0.246, 0.242, 0.254, 0.0])
    sigma = optics.blur_sigma_px(depths, 0.25, intrinsics)
    diffraction = 0.42 * 0.55 * 8.0 / 3.45
    assert sigma[0] == pytest.approx(diffraction) and sigma[4] == pytest.approx(diffraction)  # nothing rendered: in focus
    assert sigma[2] > sigma[1] > sigma[0] and sigma[3] > sigma[0]
    focal = 8000 * 3.45e-6
    coc_px = (focal / 8.0) * focal * 0.008 / (0.242 * (0.25 - focal)) / 3.45e-6
    assert sigma[2] == pytest.approx(np.hypot(coc_px / 4, diffraction))
    assert np.all(Optics().blur_sigma_px(depths, 0.25, intrinsics) == 0.0)
    image = np.zeros((41, 41, 3), dtype=np.float32)
    image[20, 20] = 1000.0
    spread = blur_by_depth(image, np.full((41, 41), 2.0))
    assert spread.sum() == pytest.approx(3000.0, rel=1e-3)
    rows = spread[:, 20, 0] / spread[:, 20, 0].sum()
    assert np.sqrt(np.sum(rows * (np.arange(41) - 20) ** 2)) == pytest.approx(2.0, abs=0.05)


def test_each_pixel_is_blurred_between_the_whole_image_blurs_at_the_levels_around_its_sigma() -> None:
    rng = np.random.default_rng(5)
    image = rng.uniform(0.0, 255.0, size=(70, 90, 3)).astype(np.float32)
    rows, columns = np.mgrid[0:70, 0:90]
    sigma = 7.0 * columns / 89.0  # in focus at the left edge, 7 px at the right
    sigma[30:40, 10:20] = 11.0  # a far-off patch, between the two top levels
    sigma[0, 0] = 20.0  # beyond the last level: blurred at it
    levels = np.asarray(BLUR_LEVELS_PX)
    whole = [image if level == 0 else cv2.GaussianBlur(image, (0, 0), level, borderType=cv2.BORDER_REFLECT) for level in levels]
    clipped = np.minimum(sigma, levels[-1])
    upper = np.clip(np.searchsorted(levels, clipped), 1, len(levels) - 1)
    t = (clipped - levels[upper - 1]) / (levels[upper] - levels[upper - 1])
    expected = np.empty_like(image)
    for r, c in zip(rows.ravel(), columns.ravel(), strict=True):
        k = upper[r, c]
        expected[r, c] = (1 - t[r, c]) * whole[k - 1][r, c] + t[r, c] * whole[k][r, c]
    assert np.allclose(blur_by_depth(image, sigma), expected, atol=1e-3)
    assert np.array_equal(blur_by_depth(image, np.zeros((70, 90))), image)


@pytest.mark.slow
def test_the_key_lamp_casts_the_part_and_leads_shadows_on_the_board(tmp_path: Path) -> None:
    lit, shadowed = _frames(_cell(tmp_path, "lit")), _frames(_cell(tmp_path, "shadowed", shadows=True))
    again = _frames(_cell(tmp_path, "lit"))
    for name in lit:
        darker = (_grey(lit[name]) - _grey(shadowed[name])) > 12
        assert darker.sum() > 1000, name
        assert ((_grey(lit[name]) - _grey(again[name])) > 12).sum() < 50, "the same world renders the same"
        assert ((_grey(shadowed[name]) - _grey(lit[name])) > 12).sum() < 50, "a shadow only takes light away"


def test_the_silkscreen_outlines_each_footprint_off_register() -> None:
    led = load_recipe(COMPONENTS / "led.yaml")
    size = (80.0, 60.0)
    centred = board_print([led], size, (0.05, 0.32, 0.12), np.zeros(2), 0.15, np.random.default_rng(0))
    shifted = board_print([led], size, (0.05, 0.32, 0.12), np.array([1.0, -0.5]), 0.15, np.random.default_rng(0))
    assert centred.shape == (1200, 1600, 4)

    def ink(image: np.ndarray) -> np.ndarray:
        rows, cols = np.nonzero(image[..., 0] > 150)
        return np.array([cols.mean(), rows.mean()])

    bx, by = led.target.board_position_mm
    expected = np.array([(bx + size[0] / 2) * PRINT_PX_PER_MM, (by + size[1] / 2) * PRINT_PX_PER_MM])
    assert ink(centred) == pytest.approx(expected, abs=1.0), "the LED's round outline centred on its footprint"
    assert ink(shifted) - ink(centred) == pytest.approx([20.0, -10.0], abs=0.5)
    radius = np.hypot(*(np.argwhere(centred[..., 0] > 150)[:, ::-1] - expected).T)
    assert np.median(radius) == pytest.approx(led.body.size_mm[0] / 2 * PRINT_PX_PER_MM, abs=2.0)
    mask = centred[..., 1][centred[..., 0] < 100].astype(float)
    assert 2.0 < mask.std() < 15.0, "a mask whose colour varies a little, not one flat colour"


@pytest.mark.slow
def test_the_printed_board_shows_in_the_frames(tmp_path: Path) -> None:
    plain, printed = _frames(_cell(tmp_path, "plain")), _frames(_cell(tmp_path, "printed", board_print=True))
    for name in plain:
        white = lambda image: (image.min(axis=-1) > 170).sum()  # noqa: E731
        assert white(printed[name]) > 200 + white(plain[name]), name
