"""Board jobs are validated like recipes: each problem one line naming the job file and the field."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from core.board_job import load_board_job
from core.errors import ConfigError
from tests.conftest import COMPONENTS, ROOT, SIM_CELL

JOB = ROOT / "configs" / "boards" / "five-components.yaml"


@pytest.fixture
def write_job(tmp_path: Path) -> Callable[..., Path]:
    def write(changes: dict | None = None, components: list[str] | None = None) -> Path:
        data = yaml.safe_load(JOB.read_text())
        data["components"] = [str(COMPONENTS / f"{name}.yaml") for name in ("ph", "led", "c1", "dsub", "c2")]
        if components is not None:
            data["components"] = components
        data.update(changes or {})
        path = tmp_path / "job.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


def check(path: Path) -> tuple[int, list[str]]:
    result = CliRunner().invoke(app, ["check", str(path), "--cell", str(SIM_CELL)])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result.exit_code, [line for line in result.output.splitlines() if line.startswith("error:")]


def test_the_shipped_job_validates_with_its_five_components_in_order() -> None:
    job, recipes = load_board_job(JOB)
    assert [r.name for r in recipes.values()] == ["ph", "led", "c1", "dsub", "c2"] and job.boards == 20
    assert check(JOB) == (0, [])


def test_an_unknown_recipe_is_named(write_job: Callable[..., Path], tmp_path: Path) -> None:
    path = write_job(components=[str(COMPONENTS / "led.yaml"), str(tmp_path / "resistor.yaml")])
    assert check(path) == (2, [f"error: {path}: components[1]: no recipe at {tmp_path / 'resistor.yaml'}"])


def test_a_component_twice_is_refused(write_job: Callable[..., Path]) -> None:
    path = write_job(components=[str(COMPONENTS / "led.yaml"), str(COMPONENTS / "c1.yaml"), str(COMPONENTS / "led.yaml")])
    code, errors = check(path)
    assert code == 2 and errors == [f"error: {path}: components[2]: component 'led' is already components[0]; "
                                    "a board takes each component once (give the other one its own name)"]


def test_overlapping_pads_between_the_jobs_components_name_the_recipe(write_job: Callable[..., Path], tmp_path: Path) -> None:
    data = yaml.safe_load((COMPONENTS / "c1.yaml").read_text())
    data["target"]["board_position_mm"] = [0.5, 18.0]  # on the LED's pads
    data["feeder"]["pick_position_mm"] = [300.0, 120.0, 30.0]
    moved = tmp_path / "c1.yaml"
    moved.write_text(yaml.safe_dump(data))
    code, errors = check(write_job(components=[str(COMPONENTS / "led.yaml"), str(moved)]))
    assert code == 2 and len(errors) == 1 and errors[0].startswith(f"error: {moved}: target.board_position_mm: a pad of 'c1'")


def test_a_component_without_a_feeder_of_its_own_is_refused(write_job: Callable[..., Path], tmp_path: Path) -> None:
    data = yaml.safe_load((COMPONENTS / "c1.yaml").read_text())
    data["feeder"]["pick_position_mm"] = yaml.safe_load((COMPONENTS / "led.yaml").read_text())["feeder"]["pick_position_mm"]
    shared = tmp_path / "c1.yaml"
    shared.write_text(yaml.safe_dump(data))
    path = write_job(components=[str(COMPONENTS / "led.yaml"), str(shared)])
    assert check(path) == (2, [f"error: {path}: components[1]: 'c1' has no feeder of its own: its pick position is 0.0 mm from 'led''s"])


def test_a_component_off_the_jobs_smaller_board_is_refused(write_job: Callable[..., Path]) -> None:
    path = write_job({"board": {"position_mm": [400.0, 0.0, 20.0], "yaw_deg": 0.0, "size_mm": [40.0, 60.0, 1.6]}})
    code, errors = check(path)
    assert code == 2 and errors and all("is off the 40 x 60 mm board" in line for line in errors)


def test_a_bad_failure_policy_names_the_field(write_job: Callable[..., Path]) -> None:
    path = write_job({"on_component_failure": "retry_forever"})
    with pytest.raises(ConfigError) as info:
        load_board_job(path)
    assert info.value.field == "on_component_failure"


def test_a_component_hidden_by_one_inserted_before_it_is_refused_with_the_order_that_works(write_job: Callable[..., Path]) -> None:
    path = write_job(components=[str(COMPONENTS / f"{name}.yaml") for name in ("dsub", "ph")])
    code, errors = check(path)
    assert code == 2 and errors == [
        f"error: {path}: components[1]: 'ph': 'dsub', inserted before it, hides part of its crop from camera '{camera}' "
        f"({hidden} of 5 crop points); insert 'ph' before 'dsub'"
        for camera, hidden in (("cam_left", 3), ("cam_right", 4))  # the header's crops are on its last pin, next to the D-sub
    ]
    assert check(write_job(components=[str(COMPONENTS / f"{name}.yaml") for name in ("ph", "dsub")])) == (0, [])


def test_commands_that_take_one_component_refuse_a_board_job_with_what_takes_it(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["train", str(JOB), "--workspace", str(tmp_path / "ws")])
    assert result.exit_code == 2 and "`cell train` takes one component's recipe (`cell run` takes a board job too)" in result.output


def test_a_board_job_is_evaluated_on_its_own(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["evaluate", str(JOB), str(COMPONENTS / "led.yaml"), "--workspace", str(tmp_path / "ws"),
                                      "--out", str(tmp_path / "eval")])
    assert result.exit_code == 2 and f"{JOB}: a board job is evaluated on its own" in result.output
