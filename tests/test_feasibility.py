"""Recipes that cannot be real are refused before anything moves: one line per problem, exit 2;
generated recipes never make a traceback, and every accepted one runs a cycle in the sim."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cell.cli.main import app
from tests.conftest import COMPONENTS, SIM_CELL

NAN, INF = float("nan"), float("inf")

WHY_EXAMPLES = {
    "rotation NaN": ({"target": {"board_rotation_deg": NAN}}, "target.board_rotation_deg: Input should be a finite number"),
    "pick at infinity": ({"feeder": {"pick_position_mm": [INF, 50, 30]}}, "feeder.pick_position_mm[0]: Input should be a finite number"),
    "inserted upwards": ({"target": {"insertion_direction": [0, 0, 1]}}, "target.insertion_direction: [0.0, 0.0, 1.0] is 180 deg"),
    "inserted sideways": ({"target": {"insertion_direction": [1, 0, 0]}}, "target.insertion_direction: [1.0, 0.0, 0.0] is 90 deg"),
    "off the board": ({"target": {"board_position_mm": [500, 18]}}, "target.board_position_mm: the pad of pins[0] at (498.73, 18.00) mm is off the 80 x 60 mm board"),
    "feeder out of reach": ({"feeder": {"pick_position_mm": [900, 50, 30]}}, "feeder.pick_position_mm: the TCP would go to (900.0, 50.0, 30.0) mm: x = 900.0 mm is outside the cell's workspace box"),
    "search reaches a neighbour": ({"target": {"board_position_mm": [17.5, 15]}}, "spiral.search_radius_mm: pins[1] can reach a hole of 'c1'"),
}


def invoke(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(app, args)
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    return result.exit_code, result.output


@pytest.mark.parametrize("case", sorted(WHY_EXAMPLES))
def test_an_impossible_recipe_is_refused_by_check_and_run_with_one_line(
    case: str, write_recipe: Callable[..., Path], tmp_path: Path
) -> None:
    changes, expected = WHY_EXAMPLES[case]
    bad = write_recipe("led", changes, name="bad.yaml")
    for command in (["check", str(bad)], ["run", str(bad), "--insertions", "1", "--workspace", str(tmp_path / "ws")]):
        code, output = invoke([*command, "--cell", str(SIM_CELL)])
        errors = [line for line in output.splitlines() if line.startswith("error:")]
        assert code == 2
        assert len(errors) == 1 and errors[0].startswith(f"error: {bad}: {expected}"), output
    assert not list((tmp_path / "ws").glob("*/runs")), "refused before a run directory, let alone a motion"


def test_a_crop_wider_than_the_window_widens_it_and_one_wider_than_the_sensor_is_one_line_per_camera(
    write_recipe: Callable[..., Path]
) -> None:
    wide = write_recipe("led", {"servo": {"crop_span_mm": 14.0}}, name="wide.yaml")  # 448 px at the hole: more than window_px
    code, output = invoke(["check", str(wide), "--cell", str(SIM_CELL)])
    assert code == 0, output
    bad = write_recipe("led", {"servo": {"crop_span_mm": 80.0}}, name="huge.yaml")  # 2560 px: more than the sensor's 2048 rows
    code, output = invoke(["check", str(bad), "--cell", str(SIM_CELL)])
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 2, output
    for line, camera in zip(errors, ("cam_left", "cam_right"), strict=True):
        assert line.startswith(f"error: {bad}: servo.crop_span_mm: the crop's corner at ")
        assert f"is outside camera {camera}'s sensor" in line


def test_a_reject_bin_outside_the_workspace_names_the_cell(write_cell: Callable[..., Path]) -> None:
    cell = write_cell({"reject_position_mm": [300.0, -400.0, 80.0]})
    code, output = invoke(["check", str(COMPONENTS / "led.yaml"), "--cell", str(cell)])
    assert code == 2 and f"error: {cell}: reject_position_mm: y = -400.0 mm is outside the cell's workspace box" in output


def test_a_slightly_tilted_insertion_within_the_cells_limit_is_accepted(write_recipe: Callable[..., Path]) -> None:
    tilted = write_recipe("led", {"target": {"insertion_direction": [math.sin(math.radians(5)), 0, -math.cos(math.radians(5))]}})
    assert invoke(["check", str(tilted), "--cell", str(SIM_CELL)])[0] == 0


# -- generated recipes ------------------------------------------------------------------------

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
anything = st.one_of(finite, st.just(NAN), st.just(INF), st.just(-INF), st.floats(min_value=-2, max_value=2))
MUTATIONS: dict[str, Any] = {
    ("target", "board_position_mm"): st.one_of(
        st.tuples(st.floats(-35, 35), st.floats(-28, 28)), st.tuples(st.floats(-60, 60), st.floats(-45, 45))
    ),
    ("target", "board_rotation_deg"): st.one_of(st.floats(-180, 180), anything),
    ("target", "insertion_direction"): st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    ("feeder", "pick_position_mm"): st.one_of(
        st.tuples(st.floats(160, 640), st.floats(-150, 240), st.floats(20, 200)),  # in the cell
        st.tuples(st.floats(0, 1000), st.floats(-500, 500), st.one_of(st.floats(0, 200), anything)),
    ),
    ("spiral", "search_radius_mm"): st.one_of(st.floats(0.05, 5), anything),
    ("servo", "max_correction_mm"): st.one_of(st.floats(0.1, 10), anything),
    ("servo", "crop_span_mm"): st.one_of(st.floats(1, 20), anything),
    ("spiral", "tolerance_mm"): st.floats(0.01, 1),
}
recipe_changes = st.tuples(
    st.sampled_from(["ph", "led", "c1", "dsub", "c2"]),
    st.dictionaries(st.sampled_from(sorted(MUTATIONS)), st.none(), max_size=3).flatmap(
        lambda keys: st.fixed_dictionaries({key: MUTATIONS[key] for key in keys})
    ),
)


def write_generated(directory: Path, component: str, changes: dict[tuple[str, str], Any]) -> Path:
    data = yaml.safe_load((COMPONENTS / f"{component}.yaml").read_text())
    for (section, field), value in changes.items():
        data.setdefault(section, {})[field] = list(value) if isinstance(value, tuple) else value
    path = directory / f"{component}-generated.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recipe_changes)
def test_generated_recipes_never_make_a_traceback_and_name_the_file(tmp_path: Path, generated: tuple[str, dict]) -> None:
    component, changes = generated
    path = write_generated(tmp_path, component, changes)
    code, output = invoke(["check", str(path), "--cell", str(SIM_CELL)])
    assert code in (0, 2)
    if code == 2:
        errors = [line for line in output.splitlines() if line.startswith("error:")]
        assert errors and all(line.startswith(f"error: {path}: ") or line.startswith(f"error: {SIM_CELL}") for line in errors), output


@pytest.mark.slow  # 5 s: a simulated cycle for each of 12 generated recipes
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recipe_changes)
def test_every_accepted_generated_recipe_runs_a_cycle_in_the_sim(tmp_path_factory: pytest.TempPathFactory, generated: tuple[str, dict]) -> None:
    component, changes = generated
    directory = tmp_path_factory.mktemp("generated")
    path = write_generated(directory, component, changes)
    if invoke(["check", str(path), "--cell", str(SIM_CELL)])[0] != 0:
        event("refused")
        return
    event("accepted")
    workspace = directory / "ws"
    code, output = invoke(["run", str(path), "--cell", str(SIM_CELL), "--insertions", "1", "--workspace", str(workspace),
                           "--no-snapshots", "--no-learning", "--seed", "5"])
    assert code == 0, output
    (summary,) = workspace.glob("*/runs/*/summary.json")
    assert len(json.loads(summary.read_text())["records"]) == 1

