"""The tolerance layer: the sets and their sources, the contact and vibration physics, the spiral's guarantee."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cell.cli.main import app
from core.cell_config import load_cell_config
from core.errors import BackendError
from core.geometry import MM, Pose
from core.recipe import load_recipe
from core.spiral import servoed_offsets, spiral_offsets
from sim.config import SimBackendConfig
from sim.contact import LeadGeometry, euler_load_n, lateral_stiffness_n_per_m, probe
from sim.motion import LinearMove
from sim.recording import region_figures
from sim.tolerances import FACTORS, Contact, Uncertainty, Vibration, scaled_tolerances
from sim.vibration import ResidualVibration
from tests.conftest import COMPONENTS, PUBLISHED_CELL, sim_cell_copy

TOLERANCES = PUBLISHED_CELL.parent / "tolerances"
DOWN = np.array([0.0, 0.0, -1.0])


def sim_settings(cell_path: Path) -> SimBackendConfig:
    cell = load_cell_config(cell_path)
    return SimBackendConfig.model_validate(cell.backend, context={"base_dir": str(cell_path.parent)})


def test_the_default_cell_runs_in_the_published_world() -> None:
    cell = load_cell_config(PUBLISHED_CELL)
    assert cell.tolerances == "published"
    modern = load_cell_config(PUBLISHED_CELL.parent / "sim-modern.yaml")
    assert modern.tolerances == "published" and modern.profile == "modern"
    published = sim_settings(PUBLISHED_CELL)
    assert published.uncertainty.lead_tip_std_m("led") > 0 and published.vibration.participation > 0
    assert published.contact.chamfer_mm > 0 and published.contact.buckling


def test_the_ideal_cell_renders_a_pinhole_over_a_plain_board_and_the_published_one_its_lenses() -> None:
    from sim.optics import Optics
    from tests.conftest import SIM_CELL

    ideal, published = sim_settings(SIM_CELL).optics, sim_settings(PUBLISHED_CELL).optics
    assert ideal.f_number is None and not ideal.distorts and not ideal.shadows and not ideal.board_print
    assert ideal == Optics(pixel_pitch_um=ideal.pixel_pitch_um, wavelength_um=ideal.wavelength_um, silkscreen_line_mm=ideal.silkscreen_line_mm)
    assert published.f_number == 8.0 and published.distorts and published.shadows and published.board_print
    doubled = published.scaled(2.0)
    assert doubled.f_number == 4.0 and doubled.distortion[0] == pytest.approx(2 * published.distortion[0])


def test_every_published_figure_names_its_source() -> None:
    """Each number in the published set has a comment on its line or in the comment block above it."""
    lines = (TOLERANCES / "published.yaml").read_text().splitlines()
    uncited = []
    for index, line in enumerate(lines):
        if not re.match(r"^\s+[a-z_0-9]+: -?[0-9.]+(e[-+]?[0-9]+)?\s*(#.*)?$", line):
            continue
        above = next((lines[j] for j in range(index - 1, -1, -1) if not re.match(r"^\s+[a-z_0-9]+: -?[0-9.]", lines[j])), "")
        if "#" not in line and not above.strip().startswith("#"):
            uncited.append(line.strip())
    assert not uncited, f"figures without a source: {uncited}"


def test_the_2x_set_doubles_every_tolerance_but_the_calibration(tmp_path: Path) -> None:
    published = sim_settings(PUBLISHED_CELL)
    doubled_cell = sim_cell_copy(tmp_path / "cell.yaml", tolerances="2x", base=PUBLISHED_CELL)
    doubled = sim_settings(doubled_cell).with_tolerances_scaled()
    assert load_cell_config(doubled_cell).tolerances == "2x"
    assert doubled.uncertainty.hole_position_std_mm == pytest.approx(2 * published.uncertainty.hole_position_std_mm)
    assert doubled.uncertainty.lead_tip_std_mm["c1"] == pytest.approx(2 * published.uncertainty.lead_tip_std_mm["c1"])
    assert doubled.vibration.participation == pytest.approx(2 * published.vibration.participation)
    assert doubled.uncertainty.camera_position_std_mm == published.uncertainty.camera_position_std_mm
    assert doubled.tolerance_scale == 1.0


def test_one_factor_alone_leaves_the_rest_ideal() -> None:
    published = sim_settings(PUBLISHED_CELL)
    ideal_u, ideal_v = Uncertainty(lead_tip_std_mm={"default": 0.0}), Vibration()
    u, v = scaled_tolerances((published.uncertainty, published.vibration), (ideal_u, ideal_v), {"holes": 3.0})
    assert u.hole_position_std_mm == pytest.approx(3 * published.uncertainty.hole_position_std_mm)
    assert u.hole_diameter_std_mm == pytest.approx(3 * published.uncertainty.hole_diameter_std_mm)
    assert u.lead_tip_std_m("led") == 0.0 and v.participation == 0.0
    zero, _ = scaled_tolerances((published.uncertainty, published.vibration), (ideal_u, ideal_v), dict.fromkeys(FACTORS, 0.0))
    assert zero.board_translation_std_mm == 0.0 and zero.grasp_tilt_std_deg == 0.0
    with pytest.raises(ValueError, match="unknown tolerance factor"):
        scaled_tolerances((published.uncertainty, published.vibration), (ideal_u, ideal_v), {"wind": 1.0})


@pytest.mark.parametrize(
    ("tolerances", "changes", "expected"),
    [
        ("tight", None, "tolerances/tight.yaml: file not found"),
        (None, {"backend": {"uncertainty": {"hole_diameter_std_mm": -0.01}}}, "backend.uncertainty.hole_diameter_std_mm"),
        (None, {"backend": {"vibration": {"damping_ratio": float("nan")}}}, "backend.vibration.damping_ratio"),
    ],
)
def test_a_bad_tolerance_set_is_one_line_naming_the_file_and_field(
    tolerances: str | None, changes: dict[str, object] | None, expected: str, tmp_path: Path
) -> None:
    cell = sim_cell_copy(tmp_path / "cell.yaml", changes, tolerances, base=PUBLISHED_CELL)
    result = CliRunner().invoke(app, ["check", str(COMPONENTS / "led.yaml"), "--cell", str(cell)])
    assert result.exit_code == 2, result.output
    assert any(expected in line for line in result.output.splitlines()), result.output
    assert "Traceback" not in result.output


# -- contact ---------------------------------------------------------------------------------


def _led_over_holes(tip_offsets: np.ndarray | None = None) -> tuple[object, Pose, np.ndarray]:
    recipe = load_recipe(COMPONENTS / "led.yaml")
    holes = np.array([[pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0] for pin in recipe.pins])
    return recipe, Pose(np.array([0.0, 0.0, recipe.pins[0].length_mm * MM])), holes


def test_a_tip_on_the_edge_break_is_guided_in_only_while_bending_the_lead_takes_less_than_the_threshold() -> None:
    recipe, part, holes = _led_over_holes()
    clearance = (recipe.pins[0].hole_diameter_mm - recipe.pins[0].size_mm) / 2 * MM
    contact = Contact(chamfer_mm=0.05, lead_modulus_gpa={"default": 200.0})
    shifted = part.with_position(part.position + np.array([clearance + 0.02 * MM, 0.0, 0.0]))
    sharp = probe(recipe, shifted, holes, DOWN, Contact(), 5.0)
    assert not sharp.inserted and sharp.stubbed == 2
    guided = probe(recipe, shifted, holes, DOWN, contact, 5.0)
    stiffness = lateral_stiffness_n_per_m(recipe.pins[0], 200e3, recipe.pins[0].length_mm * MM)
    expected = 2 * stiffness * 0.02 * MM * (1 + 0.3) / (1 - 0.3)
    assert guided.inserted and guided.guide_force_n == pytest.approx(expected, rel=1e-3)
    assert not probe(recipe, shifted, holes, DOWN, contact, expected * 0.9).inserted  # the probe stops first
    beyond = part.with_position(part.position + np.array([clearance + 0.06 * MM, 0.0, 0.0]))
    assert probe(recipe, beyond, holes, DOWN, contact, 50.0).stubbed == 2


def test_bent_leads_shrink_the_success_region_and_tilt_swings_the_tips() -> None:
    recipe, part, holes = _led_over_holes()
    bent = LeadGeometry(np.array([[0.11 * MM, 0.0], [-0.11 * MM, 0.0]]))
    assert probe(recipe, part, holes, DOWN, Contact(), 5.0).inserted
    assert not probe(recipe, part, holes, DOWN, Contact(), 5.0, bent).inserted  # each tip 0.11 off: 0.01 beyond the 0.1 mm clearance
    tilt = math.radians(1.5)
    tilted = Pose(part.position, np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]]))
    assert not probe(recipe, tilted, holes, DOWN, Contact(), 5.0).inserted  # 5 mm leads, 1.5 deg: 0.13 mm at the tips
    longer = LeadGeometry(None, np.array([0.5 * MM, 0.5 * MM]))
    assert probe(recipe, part, holes, DOWN, Contact(), 5.0, longer).inserted  # length alone, upright: still in


def test_euler_load_of_the_shipped_leads_lies_far_above_the_probe_threshold() -> None:
    for name in ("led", "c1", "c2", "ph", "dsub"):
        recipe = load_recipe(COMPONENTS / f"{name}.yaml")
        weakest = min(euler_load_n(pin, 200e3, pin.length_mm * MM) for pin in recipe.pins)
        assert weakest > 4 * recipe.spiral.force_threshold_n
    led = load_recipe(COMPONENTS / "led.yaml").pins[0]
    assert euler_load_n(led, 200e3, 5.0 * MM) == pytest.approx(math.pi**2 * 200e3 * math.pi * 0.5**4 / 64 / 100, rel=1e-9)


def test_a_stubbed_led_buckles_only_on_a_stiff_stack(write_cell: Callable[..., Path]) -> None:
    """At the approach speed all the way (no slower band: what the cell's probing avoids,
    tests/test_probing.py) a stub's force on a stiff stack buckles a lead."""
    from tests.sim_helpers import sim_backend

    for stiffness, damaged in ((20.0, 0), (200.0, 1)):
        cell = write_cell({"backend": {"uncertainty": {"grasp_failure_probability": 0.0}, "contact": {"stiffness_n_per_mm": stiffness}}},
                          name=f"cell-{stiffness}.yaml", tolerances="published")
        sim, recipe, plan = sim_backend("led", cell)
        sim.connect()
        sim.move_linear(plan.feeder_pick)
        assert sim.gripper_close()
        far = plan.hover.with_position(plan.hover.position + np.array([1.0 * MM, 0.0, 0.0]))
        probe = (far, plan.direction, plan.hover_clearance_m, plan.probe_depth_m, recipe.spiral.force_threshold_n)
        if damaged:
            with pytest.raises(BackendError, match="above the limit backend.max_force_n"):
                sim.attempt_insertion(*probe)  # and the arm stops on the force limit
        else:
            assert sim.attempt_insertion(*probe).contact_force_n > recipe.spiral.force_threshold_n
        assert sim.part_counts()["damaged_parts"] == damaged
        sim.disconnect()


# -- vibration -------------------------------------------------------------------------------


def test_the_tool_rings_down_after_a_move_and_the_settle_rule_waits_for_it() -> None:
    mode = Vibration(frequency_hz=10.0, damping_ratio=0.05, participation=0.1)
    vibration = ResidualVibration(mode)
    move = LinearMove(Pose(np.zeros(3)), Pose(np.array([0.2, 0.0, 0.0])), 0.0, 0.25, 1.2)
    vibration.commanded(move)
    end = move.end_s
    static = 0.1 * 1.2 / mode.omega**2
    peaks = [max(abs(vibration.offset_at(end + k / 100 + t)[0]) for t in np.linspace(0, 0.1, 50)) for k in (0, 50, 100)]
    assert 0.3 * static < peaks[0] <= 2.0 * static  # of the order of p a / w^2 just after the stop
    decay = math.exp(-mode.damping_ratio * mode.omega * 0.5)
    assert peaks[1] == pytest.approx(peaks[0] * decay, rel=0.15) and peaks[2] == pytest.approx(peaks[0] * decay**2, rel=0.15)
    settled = vibration.settled_after(end, 5e-6)
    assert settled > end
    assert max(float(np.linalg.norm(vibration.offset_at(settled + t))) for t in np.linspace(0, 0.2, 200)) <= 5.5e-6
    assert not ResidualVibration(Vibration()).active and ResidualVibration(Vibration()).settled_after(1.0, 1e-6) == 1.0


@pytest.mark.slow
def test_the_encoders_do_not_see_the_vibration_but_the_cameras_wait_for_it(write_cell: Callable[..., Path]) -> None:
    from core.backend import PixelWindow
    from tests.sim_helpers import sim_backend

    cell = write_cell({"backend": {"arm": {"reported_pose_std_mm": 0.0, "repeatability_mm": 0.0},
                                   "time_model": {"capture_settle_s": 0.0, "capture_settle_to_mm": 0.005}}}, tolerances="published")
    sim, _recipe, plan = sim_backend("led", cell)
    sim.connect()
    sim.move_linear(plan.above_hole)
    sim.move_linear(plan.hover)
    assert np.allclose(sim.tcp_pose().position, plan.hover.position, atol=1e-9)
    assert float(np.linalg.norm(sim._seen_pose_at(sim.now()).position - plan.hover.position)) > 1e-6
    before = sim.now()
    frames = sim.capture({"cam_left": PixelWindow(1100, 900, 64, 64)})
    assert frames["cam_left"].timestamp_s - before > 0.05  # waited for the ring-down to fall below 5 um
    sim.disconnect()


@pytest.mark.slow
def test_a_coarse_first_look_waits_only_until_the_vibration_is_below_what_it_tolerates(write_cell: Callable[..., Path]) -> None:
    from core.backend import PixelWindow
    from tests.sim_helpers import sim_backend

    cell = write_cell({"backend": {"arm": {"reported_pose_std_mm": 0.0, "repeatability_mm": 0.0},
                                   "time_model": {"capture_settle_s": 0.0, "capture_settle_to_mm": 0.005}}}, tolerances="published")
    window = {"cam_left": PixelWindow(1100, 900, 64, 64)}
    waits = {}
    for settle_to_mm in (None, 0.02, 0.001):
        sim, _recipe, plan = sim_backend("led", cell)
        sim.connect()
        sim.move_linear(plan.above_hole)
        sim.move_linear(plan.hover)
        before = sim.now()
        frame = sim.capture(window, settle_to_mm)["cam_left"]
        waits[settle_to_mm] = frame.timestamp_s - before  # the stamp is off by under a millisecond
        tolerated = 0.005 if settle_to_mm is None else max(settle_to_mm, 0.005)
        assert sim._vibration.amplitude_at(before + waits[settle_to_mm]) <= tolerated * 1e-3 * 1.02
        sim.disconnect()
    assert waits[0.02] < waits[None] - 0.2, waits  # 4x the amplitude: ln 4 time constants (0.32 s each) sooner
    assert waits[0.001] == pytest.approx(waits[None], abs=0.005), "a caller cannot ask for more than the cell's figure"


# -- the spiral's guarantee ----------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    clearance=st.floats(0.05, 0.4), spread=st.floats(0.0, 1.0), angle=st.floats(0.0, 2 * math.pi),
    centre_r=st.floats(0.0, 1.0), centre_angle=st.floats(0.0, 2 * math.pi),
)
def test_the_spiral_finds_a_bent_part_whose_lens_holds_a_disc_of_its_tolerance(
    clearance: float, spread: float, angle: float, centre_r: float, centre_angle: float
) -> None:
    """Two round leads of radial clearance c whose tips stand d apart from where the holes want them:
    the success region is the lens of two discs of radius c whose centres are d apart, and holds a disc
    of diameter 2c - d. A spiral of that tolerance hits every such lens centred within its radius."""
    separation = spread * clearance  # bent up to one clearance: the lens keeps a disc of diameter >= c
    tolerance = 2 * clearance - separation
    radius = 1.0
    centre = centre_r * radius * np.array([math.cos(centre_angle), math.sin(centre_angle)])
    half = 0.5 * separation * np.array([math.cos(angle), math.sin(angle)])
    points = spiral_offsets(tolerance, radius)
    inside = (np.linalg.norm(points - (centre + half), axis=1) <= clearance + 1e-12) & (
        np.linalg.norm(points - (centre - half), axis=1) <= clearance + 1e-12)
    assert inside.any()


@settings(max_examples=300, deadline=None)
@given(
    tolerance=st.floats(0.05, 0.2), fine_fraction=st.floats(0.0, 1.0), radius=st.floats(0.1, 0.6),
    coarse=st.booleans(), centre_r=st.floats(0.0, 1.0), centre_angle=st.floats(0.0, 2 * math.pi),
)
def test_after_servoing_the_pattern_finds_a_half_tolerance_disc_near_the_aim_and_a_tolerance_disc_anywhere_within_the_budget(
    tolerance: float, fine_fraction: float, radius: float, coarse: bool, centre_r: float, centre_angle: float
) -> None:
    """A disc of diameter tolerance/2 centred within the fine radius, or one of the tolerance centred
    within the budget, holds a point of the pattern; and the pattern stays inside the budget's covering ring."""
    fine_radius = fine_fraction * radius
    points = servoed_offsets(tolerance, fine_radius, radius)
    diameter, reach = (tolerance, radius) if coarse else (tolerance / 2, fine_radius)
    centre = centre_r * reach * np.array([math.cos(centre_angle), math.sin(centre_angle)])
    assert (np.linalg.norm(points - centre, axis=1) <= diameter / 2 + 1e-12).any()
    assert np.hypot(points[:, 0], points[:, 1]).max() <= radius + tolerance / 2 + 1e-9
    assert len(np.unique(np.round(points, 12), axis=0)) == len(points), "no point is tried twice"


@settings(max_examples=60, deadline=None)
@given(spread=st.floats(0.2, 1.6), angle=st.floats(0.0, math.pi), across=st.floats(0.0, 0.3), along=st.floats(-0.05, 0.05))
def test_a_lens_reads_as_thin_across_the_line_between_its_two_discs_and_long_along_it(
    spread: float, angle: float, across: float, along: float
) -> None:
    """The truth's figures of a success region (as the records carry them): two discs of radius c whose
    centres stand d apart leave a lens 2c - d wide along the line between them and 2 sqrt(c^2 - d^2/4)
    long across it; a position off its centre is read for how much of that lies across the thin direction."""
    c, step = 0.1 * MM, 0.005 * MM
    d = spread * c
    line = np.array([math.cos(angle), math.sin(angle), 0.0])
    square = np.array([-math.sin(angle), math.cos(angle), 0.0])
    n = 30
    grid = np.array([[i * step, j * step, 0.0] for i in range(-n, n + 1) for j in range(-n, n + 1)])
    lens = grid[(np.linalg.norm(grid - line * d / 2, axis=1) <= c) & (np.linalg.norm(grid + line * d / 2, axis=1) <= c)]
    figures = region_figures(lens, line * across * MM + square * along * MM, np.array([0.0, 0.0, -1.0]), step)
    assert figures["width_mm"] == pytest.approx((2 * c - d) / MM, abs=0.011)
    assert figures["length_mm"] == pytest.approx(2 * math.sqrt(c**2 - d**2 / 4) / MM, abs=0.011)
    assert figures["width_mm"] <= figures["length_mm"] + 1e-9
    assert figures["across_mm"] == pytest.approx(across, abs=0.003 + 0.1 * abs(along))
    assert figures["from_centre_mm"] == pytest.approx(math.hypot(across, along), abs=0.003)
    inside = across <= (c - d / 2) / MM - 0.005 and abs(along) < 0.01
    assert (figures["to_region_mm"] <= 0.004) if inside else figures["to_region_mm"] >= 0.0


def test_the_finer_first_pass_costs_a_few_attempts_not_a_whole_finer_spiral() -> None:
    coarse, fine = spiral_offsets(0.1, 0.24), spiral_offsets(0.05, 0.24)
    servoed = servoed_offsets(0.1, 0.08, 0.24)
    assert len(coarse) < len(servoed) < len(coarse) + 0.5 * (len(fine) - len(coarse)), (len(coarse), len(servoed), len(fine))
    assert np.hypot(servoed[0, 0], servoed[0, 1]) == 0.0, "the first attempt is where servoing aimed"
