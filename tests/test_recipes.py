from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cell.cli.main import app
from cell.running.backends import backend_settings
from core.cell_config import load_cell_config
from core.errors import ConfigError
from core.recipe import load_recipe
from tests.conftest import ALL_COMPONENTS, COMPONENTS, SIM_CELL


@pytest.mark.parametrize("component", ALL_COMPONENTS)
def test_shipped_recipes_load_with_distinct_geometry(component: str) -> None:
    recipe = load_recipe(COMPONENTS / f"{component}.yaml")
    assert recipe.name == component
    assert recipe.spiral.tolerance_mm == pytest.approx(0.1)
    assert recipe.insertion_tolerance_mm >= recipe.spiral.tolerance_mm


def test_pin_header_and_dsub_have_the_largest_tolerances() -> None:
    tol = {name: load_recipe(COMPONENTS / f"{name}.yaml").insertion_tolerance_mm for name in ALL_COMPONENTS}
    assert min(tol["ph"], tol["dsub"]) > max(tol["led"], tol["c1"], tol["c2"])
    ph = load_recipe(COMPONENTS / "ph.yaml")
    xs = sorted(pin.position_mm[0] for pin in ph.pins)
    assert len(xs) >= 4 and all(b - a == pytest.approx(2.54) for a, b in zip(xs, xs[1:], strict=False))
    dsub = load_recipe(COMPONENTS / "dsub.yaml")
    assert len({pin.position_mm[1] for pin in dsub.pins}) == 2


def test_shipped_cell_config_is_valid() -> None:
    cell = load_cell_config(SIM_CELL)
    settings = backend_settings(cell, SIM_CELL)
    assert len(cell.cameras) == 2
    assert all(path.exists() for path in settings.board_recipes)  # type: ignore[attr-defined]


BAD_RECIPES = [
    ({"spiral": {"tolerance_mmm": 0.1}}, "spiral.tolerance_mmm", "unknown field"),
    ({"spiral": {"search_radius_mm": "wide"}}, "spiral.search_radius_mm", "valid number"),
    ({"body": {"size_mm": [5.0, 5.0, -1.0]}}, "body.size_mm[2]", "greater than 0"),
    ({"grasp": {"max_retries": -1}}, "grasp.max_retries", "greater than or equal to 0"),
    ({"target": {"insertion_direction": [0.0, 0.0, 0.0]}}, "target.insertion_direction", "zero vector"),
    ({"spiral": {"tolerance_mm": 0.5}}, None, "exceeds the component's insertion tolerance"),
    ({"servo": {"crop_pin": -1}}, "servo.crop_pin", "greater than or equal to 0"),
    ({"servo": {"crop_pin": 2}}, None, "servo.crop_pin 2: there are only 2 pins (0 to 1)"),
]


@pytest.mark.parametrize(("changes", "field", "message"), BAD_RECIPES)
def test_bad_recipe_names_file_and_field(write_recipe: Callable[..., Path], changes: dict, field: str | None, message: str) -> None:
    path = write_recipe("led", changes)
    with pytest.raises(ConfigError) as info:
        load_recipe(path)
    assert info.value.path == path
    assert info.value.field == field
    assert message in info.value.message


def test_impossible_geometry_is_rejected(write_recipe: Callable[..., Path]) -> None:
    pin = {"shape": "round", "size_mm": 0.5, "length_mm": 4.0, "hole_diameter_mm": 0.65, "pad_diameter_mm": 1.6}
    outside = write_recipe("led", {"pins": [{**pin, "position_mm": [4.0, 0.0]}]}, name="outside.yaml")
    with pytest.raises(ConfigError, match=r"pins\[0\].*outside the body"):
        load_recipe(outside)
    overlap = write_recipe("led", {"pins": [{**pin, "position_mm": [0.0, 0.0]}, {**pin, "position_mm": [1.0, 0.0]}]}, name="overlap.yaml")
    with pytest.raises(ConfigError, match="pads .* overlap"):
        load_recipe(overlap)
    tight = write_recipe("led", {"pins": [{**pin, "position_mm": [0.0, 0.0], "hole_diameter_mm": 0.45}]}, name="tight.yaml")
    with pytest.raises(ConfigError, match="too small for a round pin") as info:
        load_recipe(tight)
    assert info.value.field == "pins[0]"


def test_missing_required_key(tmp_path: Path) -> None:
    path = tmp_path / "partial.yaml"
    path.write_text("name: partial\nbody: {shape: box, size_mm: [1, 1, 1]}\n")
    with pytest.raises(ConfigError) as info:
        load_recipe(path)
    assert info.value.field == "pins"
    assert "missing" in info.value.message


def test_missing_file_and_broken_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_recipe(tmp_path / "nope.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML: line"):
        load_recipe(broken)


def test_unknown_backend_and_bad_backend_field(write_cell: Callable[..., Path]) -> None:
    path = write_cell({"backend": {"type": "teleport"}})
    with pytest.raises(ConfigError) as info:
        backend_settings(load_cell_config(path), path)
    assert info.value.field == "backend.type"
    assert "unknown backend 'teleport' (known: sim, ur)" in info.value.message
    path = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 2.0}}}, name="bad.yaml")
    with pytest.raises(ConfigError) as info:
        backend_settings(load_cell_config(path), path)
    assert info.value.field == "backend.uncertainty.grasp_failure_probability"


def test_cli_reports_one_line_and_exit_code_2(
    write_recipe: Callable[..., Path], write_cell: Callable[..., Path], tmp_path: Path
) -> None:
    runner = CliRunner()
    bad = write_recipe("led", {"spiral": {"probe_depth_mm": -2}})
    result = runner.invoke(app, ["check", str(bad), "--cell", str(SIM_CELL)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    error_lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert error_lines == [f"error: {bad}: spiral.probe_depth_mm: Input should be greater than 0"]
    result = runner.invoke(app, ["run", str(bad), "--cell", str(SIM_CELL), "--workspace", str(tmp_path / "ws")])
    assert result.exit_code == 2 and "spiral.probe_depth_mm" in result.output
    unknown = write_cell({"backend": {"type": "teleport"}})
    result = runner.invoke(app, ["run", str(COMPONENTS / "led.yaml"), "--cell", str(unknown), "--workspace", str(tmp_path / "ws")])
    assert result.exit_code == 2 and "backend.type: unknown backend" in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_a_new_component_on_top_of_another_footprint_is_refused(write_recipe: Callable[..., Path], tmp_path: Path) -> None:
    clash = write_recipe("c1", {"name": "resistor", "target": {"board_position_mm": [0.5, 18.0]}}, name="resistor.yaml")
    code_result = CliRunner().invoke(app, ["run", str(clash), "--cell", str(SIM_CELL), "--insertions", "1", "--workspace", str(tmp_path / "ws")])
    assert code_result.exit_code == 2
    assert f"{clash}: target.board_position_mm: a pad of 'resistor'" in code_result.output
    assert "overlaps a pad of 'led'" in code_result.output


def test_a_confidence_gate_with_one_held_out_insertion_is_refused_before_any_data_is_collected(write_recipe: Callable[..., Path]) -> None:
    single = write_recipe("led", {"training": {"validation_insertions": 1}}, name="single.yaml")
    with pytest.raises(ConfigError, match=r"final_confidence 0.9 needs training.validation_insertions of at least 2") as info:
        load_recipe(single)
    assert info.value.path == single and "final_confidence: null" in str(info.value)
    assert load_recipe(write_recipe("led", {"training": {"validation_insertions": 1, "final_confidence": None}}, name="figure.yaml"))
