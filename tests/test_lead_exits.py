"""Parts whose leads leave the body at its sides (a DIP's), held by the faces the leads do not leave:
the recipe's checks, the rendered leads and fingers, and a cycle in the simulator."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from py_trees.common import Status
from typer.testing import CliRunner

from behaviors import keys
from cell.cli.main import app
from core.errors import ConfigError
from core.recipe import load_recipe
from tests.conftest import ALL_COMPONENTS, COMPONENTS, SIM_CELL
from tests.sim_helpers import sim_backend
from tests.test_tree import run_cycle

DIP8 = COMPONENTS / "more" / "dip8.yaml"
# what the shipped recipes' datasets were collected under, before leads could leave a body's side or a
# recipe say which faces the fingers hold: a recipe that uses neither keeps its datasets
APPEARANCE_BEFORE = {"c1": "ed0257a3fe88f2cb", "c2": "ddfd339f754b9c35", "dsub": "dae8960a83661ead",
                     "led": "1f52774f19dcc6fa", "ph": "a80a1dce9abd9ae9"}


def _dip(tmp_path: Path, edit: Any) -> Path:
    data = yaml.safe_load(DIP8.read_text())
    edit(data)
    path = tmp_path / "dip.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_a_dip_recipe_has_its_leads_leave_the_long_sides_and_is_held_by_its_ends() -> None:
    dip = load_recipe(DIP8)
    assert len(dip.pins) == 8
    assert all(not dip.body.contains_xy(pin.position_mm) and pin.exit_height_mm == 1.5 for pin in dip.pins)
    assert {dip.body.exit_face(pin.position_mm) for pin in dip.pins} == {("y", -1), ("y", 1)}
    assert dip.body.gripped_axis == "x" and dip.body.grip_width_mm == pytest.approx(9.4)
    assert dip.servo.crop_pin == 0


@pytest.mark.parametrize("component", ALL_COMPONENTS)
def test_a_recipe_that_uses_neither_new_field_keeps_its_datasets(component: str) -> None:
    recipe = load_recipe(COMPONENTS / f"{component}.yaml")
    assert recipe.body.grip_axis is None and all(pin.exit_height_mm is None for pin in recipe.pins)
    assert recipe.appearance_hash() == APPEARANCE_BEFORE[component]
    assert recipe.body.grip_width_mm == min(recipe.body.size_mm[:2])


def _no_exit_height(data: dict[str, Any]) -> None:
    del data["pins"][0]["exit_height_mm"]


def _held_by_the_lead_sides(data: dict[str, Any]) -> None:
    data["body"]["grip_axis"] = "y"


def _exit_above_the_body(data: dict[str, Any]) -> None:
    data["pins"][2]["exit_height_mm"] = 3.3


def _off_a_corner(data: dict[str, Any]) -> None:
    data["pins"][0]["position_mm"] = [-5.0, -3.81]


def _exit_under_the_body(data: dict[str, Any]) -> None:
    data["pins"][0]["position_mm"] = [-3.81, -2.0]


def _a_cylinder_body(data: dict[str, Any]) -> None:
    data["body"] = {"shape": "cylinder", "size_mm": [6.0, 6.0, 3.3]}


@pytest.mark.parametrize(("edit", "message"), [
    (_no_exit_height, "pins[0] at (-3.81, -3.81) mm lies outside the body footprint; a lead that leaves the body at a side "
                      "(a DIP's) needs pins[0].exit_height_mm"),
    (_held_by_the_lead_sides, "pins[0] at (-3.81, -3.81) mm leaves the body through its -y side, where the fingers hold it "
                              "(they close along y); set body.grip_axis: x"),
    (_exit_above_the_body, "pins[2].exit_height_mm 3.3 must be below the body's height (3.3 mm)"),
    (_off_a_corner, "pins[0] at (-5, -3.81) mm lies off a corner of the body"),
    (_exit_under_the_body, "pins[0] at (-3.81, -2) mm lies under the body, so its lead leaves through the bottom"),
    (_a_cylinder_body, "leads that leave a cylinder body at its side are not supported"),
])
def test_a_lead_that_cannot_leave_the_body_as_described_is_refused(tmp_path: Path, edit: Any, message: str) -> None:
    path = _dip(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_recipe(path)
    assert info.value.path == path
    assert message in info.value.message


def test_cell_check_refuses_a_dip_without_exit_heights_in_one_line(tmp_path: Path) -> None:
    path = _dip(tmp_path, lambda data: [pin.pop("exit_height_mm") for pin in data["pins"]])
    result = CliRunner().invoke(app, ["check", str(path), "--cell", str(SIM_CELL)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and f"{path}:" in errors[0] and "pins[0].exit_height_mm" in errors[0]


def _shapes(actor: Any) -> list[Any]:
    return [shape for component in actor.components if hasattr(component, "render_shapes") for shape in component.render_shapes]


def test_the_sim_draws_each_lead_out_of_the_side_and_the_fingers_on_the_ends() -> None:
    sim, recipe, _ = sim_backend("more/dip8")
    sim.connect()
    try:
        scene = sim._scene
        assert scene is not None
        part = _shapes(scene._parts[recipe.name])
        assert len(part) == 1 + 3 * len(recipe.pins)  # the body; per lead its run out of the side, the drop to the bottom, the lead
        half_y = recipe.body.size_mm[1] / 2 * 1e-3
        runs = [shape for shape in part[1:] if abs(shape.local_pose.p[2] - 1.5e-3) < 1e-9]
        assert len(runs) == len(recipe.pins)
        for shape, pin in zip(runs, recipe.pins, strict=True):  # each run lies between the side and the pin, at the exit height
            assert abs(shape.local_pose.p[1]) == pytest.approx((half_y + abs(pin.position_mm[1]) * 1e-3) / 2)
        fingers = sorted(_shapes(scene._grippers[recipe.name])[:2], key=lambda shape: shape.local_pose.p[0])
        half_x = recipe.body.size_mm[0] / 2 * 1e-3
        assert [float(shape.local_pose.p[0]) for shape in fingers] == pytest.approx([-(half_x + 1.5e-3), half_x + 1.5e-3])
        assert all(abs(float(shape.local_pose.p[1])) < 1e-12 for shape in fingers)
    finally:
        sim.disconnect()


def test_a_dip_goes_in_by_spiral_search_in_the_simulator(write_cell: Callable[..., Path]) -> None:
    sim, recipe, plan = sim_backend("more/dip8", write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}}}))
    assert plan.gripper_open_m == pytest.approx((9.4 + 4.0) * 1e-3)  # opened past the ends it holds, not the sides
    status, values, _ = run_cycle(sim, recipe, plan, (0.3, -0.2))
    assert status == Status.SUCCESS
    assert values[keys.ATTEMPTS] > 1 and values[keys.GRASP_ATTEMPTS] == 1
    assert sim.part_counts() == {"rejected_parts": 0, "dropped_parts": 0, "damaged_parts": 0, "uninsertable_grasps": 0}
    assert recipe.name in sim._inserted  # the simulator's own account: the part sits in its holes


def test_every_recipe_beyond_the_five_passes_the_physical_checks_in_the_default_cell() -> None:
    recipes = sorted((COMPONENTS / "more").glob("*.yaml"))
    assert {path.stem for path in recipes} >= {"dip8", "boxheader-2x5", "to92"}
    result = CliRunner().invoke(app, ["check", *(str(path) for path in recipes), "--cell", str(SIM_CELL)])
    assert result.exit_code == 0, result.output
    assert all(f"{path}: ok" in result.output for path in recipes)
