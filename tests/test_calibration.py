"""`cell calibrate` in the simulator: a ChArUco board held by the arm, rendered by SAPIEN; the
result checked against the simulator's true cameras (which the controller never sees)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from cell.commissioning.camera_calibration import calibrate, default_mount, pose_error
from cell.running.backends import create_backend
from core.cell_config import load_cell_config
from core.charuco import CharucoBoardSpec, detect_board
from tests.conftest import SIM_CELL


def run_cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(app, args)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def test_the_printed_board_is_found_with_every_corner() -> None:
    spec = CharucoBoardSpec()
    found = detect_board(spec, spec.image(px_per_mm=20.0))
    assert found is not None and len(found) == spec.corner_count
    assert np.allclose(found.image_points / 20.0 * 1e-3, found.object_points[:, :2], atol=0.05e-3), "corners where printed"


@pytest.mark.slow
def test_calibration_in_the_sim_recovers_the_true_cameras(tmp_path: Path) -> None:
    cell = load_cell_config(SIM_CELL)
    backend = create_backend(cell, SIM_CELL, {}, np.random.default_rng([0, 0]))
    backend.connect()
    spec = CharucoBoardSpec()
    results = calibrate(backend, cell, spec, default_mount(spec), views_per_camera=12, search_mm=5.0)
    truth = backend.true_camera_poses()  # type: ignore[attr-defined]
    for result, camera in zip(results, cell.cameras, strict=True):
        assert abs(result.intrinsics.fx / camera.intrinsics.fx - 1) < 0.005 and abs(result.intrinsics.fy / camera.intrinsics.fy - 1) < 0.005
        nominal_mm, nominal_deg = pose_error(camera.extrinsics.cell_from_camera(), truth[camera.name])
        assert result.truth_error is not None
        calibrated_mm, calibrated_deg = result.truth_error
        assert calibrated_mm < 0.2 < nominal_mm and calibrated_deg < 0.05 < nominal_deg, (result.truth_error, nominal_mm, nominal_deg)
        assert result.truth_hole_px is not None and result.nominal_truth_hole_px is not None
        assert result.truth_hole_px < 2.0 < 10 * result.truth_hole_px < result.nominal_truth_hole_px, "the crops now centre the hole"


@pytest.mark.slow
def test_calibration_fits_the_lens_distortion_the_sim_renders(write_cell: Callable[..., Path]) -> None:
    k1 = -0.3  # a strong barrel, so that the fit has something to find in the board's views
    cell_path = write_cell({"backend": {"optics": {"distortion": [k1, 0.0, 0.0, 0.0, 0.0]}}})
    cell = load_cell_config(cell_path)
    assert all(camera.intrinsics.distortion == (0.0, 0.0, 0.0, 0.0, 0.0) for camera in cell.cameras), "the controller believes a pinhole"
    backend = create_backend(cell, cell_path, {}, np.random.default_rng([0, 0]))
    backend.connect()
    spec = CharucoBoardSpec()
    results = calibrate(backend, cell, spec, default_mount(spec), views_per_camera=12, search_mm=5.0)
    for result in results:
        assert result.intrinsics.distortion[0] == pytest.approx(k1, rel=0.3)
        assert result.truth_error is not None
        calibrated_mm, _ = result.truth_error  # k1 trades against the rotation: the hole's pixel is what the cell uses
        assert calibrated_mm < 0.3, result.truth_error
        assert result.truth_hole_px is not None and result.nominal_truth_hole_px is not None
        assert result.truth_hole_px < 2.0 < result.nominal_truth_hole_px, (result.truth_hole_px, result.nominal_truth_hole_px)


@pytest.mark.slow
def test_cell_calibrate_writes_a_cell_config_that_loads_and_keeps_the_old_one(tmp_path: Path) -> None:
    out = tmp_path / "calibrated.yaml"
    out.write_text("# an older calibration\n")
    code, output = run_cli(["calibrate", str(SIM_CELL), "--views", "8", "--search-mm", "5", "--out", str(out)])
    assert code == 0, output
    assert "against the simulator's truth" in output and (tmp_path / "calibrated.yaml.bak").read_text() == "# an older calibration\n"
    calibrated = load_cell_config(out)
    assert [c.name for c in calibrated.cameras] == ["cam_left", "cam_right"]
    assert calibrated.board == load_cell_config(SIM_CELL).board, "everything but the cameras from the cell it builds on"
    written = yaml.safe_load(out.read_text())
    assert (out.parent / written["extends"]).resolve() == SIM_CELL.resolve()
    assert all((out.parent / r).resolve().is_file() for r in written["backend"]["board_recipes"]), "re-based on the new file"
    truths = []
    for config, path in ((calibrated, out), (load_cell_config(SIM_CELL), SIM_CELL)):
        backend = create_backend(config, path, {}, np.random.default_rng(0))
        backend.connect()
        truths.append(backend.true_camera_poses())  # type: ignore[attr-defined]
    for name in ("cam_left", "cam_right"):
        assert np.allclose(truths[0][name].as_matrix(), truths[1][name].as_matrix()), "a calibration moves the belief, not the cameras"


@pytest.mark.parametrize(
    ("board", "views", "message"),
    [
        ({"dictionary": "DICT_4X4_50"}, 3, "the board was found in 0 views, 6 needed"),
        ({}, 3, "views, 6 needed"),
    ],
)
@pytest.mark.slow
def test_a_board_not_seen_or_too_few_views_is_one_line_and_exit_2(tmp_path: Path, board: dict, views: int, message: str) -> None:
    board_file = tmp_path / "board.yaml"
    board_file.write_text(yaml.safe_dump(board))
    code, output = run_cli(["calibrate", str(SIM_CELL), "--board", str(board_file), "--views", str(views), "--search-mm", "3",
                            "--out", str(tmp_path / "c.yaml")])
    assert code == 2 and output.startswith("error:") and message in output and output.strip().count("\n") == 0, output
    assert not (tmp_path / "c.yaml").exists()


def test_a_wrong_board_definition_is_refused_before_anything_moves(tmp_path: Path) -> None:
    board_file = tmp_path / "board.yaml"
    board_file.write_text(yaml.safe_dump({"square_mm": 5.0, "marker_mm": 6.0}))
    code, output = run_cli(["calibrate", str(SIM_CELL), "--board", str(board_file)])
    assert code == 2 and str(board_file) in output and "marker_mm" in output and output.strip().count("\n") == 0, output


@pytest.mark.slow
def test_a_board_placed_where_the_tcp_touched_it_gives_the_cameras_poses(tmp_path: Path, write_cell: Callable[..., Path]) -> None:
    placed = {"origin_mm": [382.5, 12.5, 20.3], "yaw_deg": 0.0}
    cell_path = write_cell({"backend": {"placed_calibration_board": placed}})
    spec = CharucoBoardSpec()
    from sim.config import PlacedBoard

    truth_board = PlacedBoard.model_validate(placed).cell_from_board()
    width, height = spec.size_m
    touch = np.random.default_rng(3)  # the operator's touches: a UR's repeatability, 0.01 mm

    def touched(point: list[float]) -> list[float]:
        return (truth_board.apply(np.array(point)) / 1e-3 + touch.normal(0.0, 0.01, 3)).tolist()

    touches = tmp_path / "touched.yaml"
    touches.write_text(yaml.safe_dump({"origin_mm": touched([0, 0, 0]), "x_edge_mm": touched([width, 0, 0]),
                                       "y_edge_mm": touched([0, height, 0])}))
    out = tmp_path / "placed.yaml"
    code, output = run_cli(["calibrate", str(cell_path), "--placed", str(touches), "--out", str(out)])
    assert code == 0, output
    # one view, and the board's pose only as good as three touches 25-35 mm apart: looser than a held board
    for line in output.splitlines()[:2]:
        truth = line.split("against the simulator's truth: ")[1]
        mm, deg = float(truth.split(" mm, ")[0]), float(truth.split(" mm, ")[1].split(" deg")[0])
        hole_px, before_px = float(truth.split("the hole ")[1].split(" px")[0]), float(truth.split("old calibration ")[1].split(" px")[0])
        assert mm < 0.5 and deg < 0.1 and hole_px < 3.0 and before_px > 10 * hole_px, line
    assert load_cell_config(out).cameras[0].intrinsics == load_cell_config(cell_path).cameras[0].intrinsics, "one view: intrinsics kept"
    skewed = tmp_path / "skewed.yaml"
    skewed.write_text(yaml.safe_dump({"origin_mm": [380, 10, 20], "x_edge_mm": [415, 10, 20], "y_edge_mm": [414, 8, 20]}))
    code, output = run_cli(["calibrate", str(cell_path), "--placed", str(skewed), "--out", str(tmp_path / "no.yaml")])
    assert code == 2 and "not at right angles" in output and not (tmp_path / "no.yaml").exists()
