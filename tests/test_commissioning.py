"""`cell commission` on the simulated cell: every step one line, the images written, a failing
dry run reported as such."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import pytest
from typer.testing import CliRunner

from cell.cli.main import app
from tests.conftest import COMPONENTS, SIM_CELL


def run_cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(app, args)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


@pytest.mark.slow
def test_commissioning_the_sim_cell_passes_every_step_and_writes_what_to_look_at(tmp_path: Path) -> None:
    code, output = run_cli(["commission", str(SIM_CELL), str(COMPONENTS / "led.yaml"), "--out", str(tmp_path)])
    lines = [line for line in output.splitlines() if line[:4] in ("OK  ", "FAIL")]
    assert code == 0, output
    assert [line.split(":")[0][5:] for line in lines] == [
        "config", "controller", "gripper", "cameras", "holes in view", "workspace", "dry run led"]
    assert all(line.startswith("OK  ") for line in lines)
    for name in ("led-cam_left.png", "led-cam_right.png"):
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and image.shape == (320, 320, 3)
    assert cv2.imread(str(tmp_path / "workspace.png")) is not None


@pytest.mark.slow
def test_a_dry_run_that_cannot_grasp_fails_its_line_and_the_command(tmp_path: Path, write_cell: Callable[..., Path]) -> None:
    cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 1.0}}})
    code, output = run_cli(["commission", str(cell), str(COMPONENTS / "led.yaml"), "--out", str(tmp_path / "out")])
    assert code == 1, output
    assert "FAIL dry run led: grasp_failed" in output and "OK   cameras" in output
