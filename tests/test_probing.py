"""A guarded descent whose stub stays inside the force margin however stiff the contact: the speed
that bounds the overshoot, the band it is slowed through and what the probes teach, and the
simulator's contact against fixtures of 20 to 1000 N/mm."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cell.cli.main import app
from core.backend import ContactResponse, Descent, InsertionAttempt
from core.cell_config import ProbePolicy, load_cell_config
from core.geometry import MM
from core.plan import plan_for
from core.probing import ContactKnowledge, overshoot_m, safe_speed_m_s
from core.recipe import load_recipe
from core.spiral import spiral_offsets
from core.workspace import CONTACT_FILE
from sim.contact import euler_load_n
from sim.descent import DescentProfile, Segment, segments
from sim.motion import trapezoid_time
from tests.conftest import COMPONENTS, SIM_CELL
from tests.sim_helpers import sim_backend

LED = COMPONENTS / "led.yaml"
RESPONSE = ContactResponse(approach_m_s=0.03, detect_s=0.02, brake_m_s2=1.5)


@pytest.mark.parametrize("stiffness_n_per_mm", [50.0, 200.0, 1000.0])
def test_the_safe_speed_overshoots_by_exactly_the_margin(stiffness_n_per_mm: float) -> None:
    speed = safe_speed_m_s(stiffness_n_per_mm * 1000.0, 10.0, RESPONSE)
    assert speed < RESPONSE.approach_m_s
    assert stiffness_n_per_mm * 1000.0 * overshoot_m(speed, RESPONSE) == pytest.approx(10.0)
    assert safe_speed_m_s(1.0, 10.0, RESPONSE) == RESPONSE.approach_m_s, "a soft contact needs no slowing"


def _band(descent: Descent) -> tuple[float, float]:
    """Where the first leg slower than the approach starts and where the speed first rises."""
    legs = descent.legs
    slow = next(i for i, (_, speed) in enumerate(legs) if speed < RESPONSE.approach_m_s)
    return legs[slow - 1][0] if slow else 0.0, legs[slow][0]


def test_the_band_narrows_from_the_tolerances_to_the_part_and_the_scatter_it_showed() -> None:
    knowledge = ContactKnowledge(ProbePolicy(max_stiffness_n_per_mm=1000.0, touch_window_mm=0.35, touch_gap_mm=0.03))
    travel, depth = 0.5 * MM, 1.0 * MM
    first = knowledge.descent(travel, depth, 5.0, RESPONSE)
    assert first is not None
    start, end = _band(first)
    assert start == pytest.approx(0.15 * MM) and end == pytest.approx(0.86 * MM), "the band, then until a contact as stiff as the bound would have crossed"
    stub = InsertionAttempt(False, 14.0, 0.56 * MM, touch_m=0.54 * MM, stiffness_n_per_m=1e6)
    knowledge.observe(stub, travel)
    start, end = _band(knowledge.descent(travel, depth, 5.0, RESPONSE) or first)
    assert start == pytest.approx(0.51 * MM) and end == pytest.approx(0.58 * MM)
    for touch_mm in (0.52, 0.56, 0.50, 0.58, 0.54):  # five more parts, touching 0.0-0.08 mm late
        knowledge.new_part()
        knowledge.observe(InsertionAttempt(False, 14.0, touch_mm * MM, touch_m=touch_mm * MM, stiffness_n_per_m=1e6), travel)
    knowledge.new_part()
    start, end = _band(knowledge.descent(travel, depth, 5.0, RESPONSE) or first)
    assert 0.43 * MM < start < 0.5 * MM and 0.59 * MM < end < 0.67 * MM
    assert knowledge.part_peaks_n == []


@settings(max_examples=300, deadline=None)
@given(touch_mm=st.floats(-0.35, 0.35), stiffness_n_per_mm=st.floats(5.0, 1000.0), known=st.booleans())
def test_no_contact_in_the_band_and_no_softer_one_overshoots_the_margin(touch_mm: float, stiffness_n_per_mm: float, known: bool) -> None:
    """Wherever in its band the part touches, and however stiff the contact up to the bound, the
    leg the force crosses the threshold on is slow enough: the peak stays within the margin."""
    policy = ProbePolicy(max_stiffness_n_per_mm=1000.0, peak_margin_n=10.0, touch_window_mm=0.35)
    knowledge = ContactKnowledge(policy)
    if known:
        knowledge.observe(InsertionAttempt(False, 14.0, 0.5 * MM, touch_m=0.5 * MM, stiffness_n_per_m=1e6), 0.5 * MM)
        knowledge.new_part()
        knowledge.touches_m = [0.0] * 4 + [0.35 * MM, -0.35 * MM]
    descent = knowledge.descent(0.5 * MM, 1.0 * MM, 5.0, RESPONSE)
    assert descent is not None
    moves = segments(1.5 * MM, RESPONSE.approach_m_s, descent)
    stiffness = stiffness_n_per_mm * 1000.0
    crossing = 0.5 * MM + touch_mm * MM + 5.0 / stiffness
    if crossing > 1.5 * MM:
        return
    speed = max(m.speed_m_s for m in moves if m.start_m <= crossing <= m.end_m)
    assert stiffness * overshoot_m(speed, RESPONSE) <= 10.0 + 1e-6


def test_a_descent_slows_into_a_slower_leg_and_stops_before_a_faster_one() -> None:
    moves = segments(1.5 * MM, 0.03, Descent(((0.3 * MM, 0.03), (0.7 * MM, 0.002))))
    assert [(m.start_m / MM, m.end_m / MM, m.speed_m_s) for m in moves] == [(0.0, 0.3, 0.03), (0.3, 0.7, 0.002), (0.7, 1.5, 0.03)]
    profile = DescentProfile(moves, 1.5)
    assert profile.speed_at(0.0) == 0.0 and profile.speed_at(1.5 * MM) == 0.0
    assert profile.speed_at(0.3 * MM) <= 0.002 + 1e-9 and profile.speed_at(0.5 * MM) == pytest.approx(0.002)
    assert min(profile.speed_at(x * MM) for x in (0.25, 0.3, 0.5)) > 0.0, "into a slower leg without a stop"
    assert profile.speed_at(0.7 * MM) == 0.0 and profile.speed_at(0.75 * MM) > 0.0, "a faster leg starts where the last stopped"
    slow = 0.4 * MM / 0.002
    assert slow < profile.time_to(1.5 * MM) < slow + trapezoid_time(0.3 * MM, 0.03, 1.5) + trapezoid_time(0.8 * MM, 0.03, 1.5)
    single = DescentProfile(segments(1.5 * MM, 0.03, None), 1.5)
    assert single.time_to(1.5 * MM) == pytest.approx(trapezoid_time(1.5 * MM, 0.03, 1.5), rel=1e-3)


def _run(cell: Path, workspace: Path) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["run", str(LED), "--cell", str(cell), "--workspace", str(workspace), "--insertions", "2",
                                      "--no-learning", "--no-snapshots", "--initial-error-mm", "0.6", "--seed", "3"])
    return result.exit_code, result.output


@pytest.mark.parametrize("stiffness_n_per_mm", [20.0, 200.0, 1000.0])
def test_the_sims_stiff_fixtures_are_probed_within_the_margin(
    write_cell: Callable[..., Path], tmp_path: Path, stiffness_n_per_mm: float
) -> None:
    cell = write_cell({"backend": {"contact": {"stiffness_n_per_mm": stiffness_n_per_mm}}})
    code, output = _run(cell, tmp_path / "ws")
    assert code == 0, output
    [summary] = [json.loads(p.read_text()) for p in (tmp_path / "ws").glob("led/runs/*/summary.json")]
    threshold, margin = load_recipe(LED).spiral.force_threshold_n, ProbePolicy().peak_margin_n
    for record in summary["records"]:
        assert record["success"] and record["attempts"] > 1, "an approach error the spiral must search"
        assert threshold < record["probe_peak_force_n"] <= threshold + margin + 1e-6, record["probe_forces_n"]


def test_a_cell_that_believes_its_fixture_soft_stops_on_the_force_limit(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell = write_cell({"backend": {"contact": {"stiffness_n_per_mm": 1000.0}}, "probe": {"max_stiffness_n_per_mm": 10.0}})
    code, output = _run(cell, tmp_path / "ws")
    assert code == 2 and "Traceback" not in output, output
    assert "above the limit backend.max_force_n = 25.0 N" in output and "not recovered automatically" in output


def test_what_the_probes_showed_is_kept_for_the_next_run_in_the_same_cell(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell = write_cell({"backend": {"contact": {"stiffness_n_per_mm": 200.0}}})
    code, output = _run(cell, tmp_path / "ws")
    assert code == 0, output
    kept = json.loads((tmp_path / "ws" / "led" / CONTACT_FILE).read_text())
    assert kept["cell"] == load_cell_config(cell).name and kept["stiffness_n_per_m"] == pytest.approx(200_000.0)
    assert len(kept["touches_m"]) == 2, "one touch per part"
    knowledge = ContactKnowledge(ProbePolicy())
    assert knowledge.load(kept, kept["cell"]) and knowledge.expected_stiffness() == pytest.approx(200_000.0)
    assert not ContactKnowledge(ProbePolicy()).load(kept, "another cell")
    (tmp_path / "ws" / "led" / CONTACT_FILE).write_text("{not json")
    code, output = _run(cell, tmp_path / "ws")
    assert code == 0 and "Traceback" not in output, output
    assert json.loads((tmp_path / "ws" / "led" / CONTACT_FILE).read_text())["stiffness_n_per_m"] == pytest.approx(200_000.0)


def test_after_its_first_stub_a_part_starts_its_attempts_a_hop_above_where_it_may_touch() -> None:
    knowledge = ContactKnowledge(ProbePolicy())
    hover = 0.5 * MM
    assert knowledge.attempt_travel(hover) == hover, "nothing known of this part yet: from the hover"
    knowledge.observe(InsertionAttempt(False, 12.0, 0.6 * MM, touch_m=0.55 * MM, stiffness_n_per_m=20_000.0), hover)
    low, _ = knowledge.touch_band()
    travel = knowledge.attempt_travel(hover)
    assert travel == pytest.approx(ProbePolicy().hop_mm * MM - low) and travel < hover
    knowledge.new_part()
    assert knowledge.attempt_travel(hover) == hover, "the next part starts from the hover again"
    assert ContactKnowledge(ProbePolicy(hop_mm=None)).attempt_travel(hover) == hover


@pytest.mark.slow
def test_a_search_that_hops_finds_the_same_point_in_less_time_within_the_margin(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    """Same seed, same world: the spiral tries the same points whether its attempts start at the hover
    or a hop above the part's touch, and the hop costs less cell time per attempt."""
    runs = {}
    for name, hop in (("hover", None), ("hop", 0.1)):
        cell = write_cell({"probe": {"hop_mm": hop}}, name=f"{name}.yaml")
        code, output = _run(cell, tmp_path / name)
        assert code == 0, output
        [summary] = [json.loads(p.read_text()) for p in (tmp_path / name).glob("led/runs/*/summary.json")]
        runs[name] = summary["records"]
    threshold, margin = load_recipe(LED).spiral.force_threshold_n, ProbePolicy().peak_margin_n
    for hover, hop in zip(runs["hover"], runs["hop"], strict=True):
        assert hover["success"] and hop["success"] and hover["attempts"] == hop["attempts"] > 5, (hover["attempts"], hop["attempts"])
        assert hop["time_s"] < hover["time_s"] - 0.02 * hover["attempts"], (hop["time_s"], hover["time_s"])
        assert max(hop["probe_forces_n"]) <= threshold + margin + 1e-6


def test_a_leg_that_ends_a_step_from_the_start_costs_a_stop_not_an_age() -> None:
    # a first leg a step long, then a faster one: the arm stops there, one step from where it started
    moves = [Segment(0.0, 2e-6, 0.002), Segment(2e-6, 1.5 * MM, 0.03)]
    profile = DescentProfile(moves, 1.5)
    assert profile.speed_at(0.0) == 0.0 and profile.speed_at(2e-6) == 0.0
    step = 2 * math.sqrt(2e-6 / 1.5)  # half speeding up, half braking over the step
    whole = profile.time_to(1.5 * MM)
    assert whole == pytest.approx(step + trapezoid_time(1.5 * MM - 2e-6, 0.03, 1.5), rel=1e-3), whole


def test_a_recipes_peak_margin_takes_the_place_of_the_cells_and_only_for_that_component() -> None:
    cell = load_cell_config(SIM_CELL)
    to92, led = load_recipe(COMPONENTS / "more" / "to92.yaml"), load_recipe(COMPONENTS / "led.yaml")
    assert to92.spiral.peak_margin_n is not None and to92.spiral.peak_margin_n != cell.probe.peak_margin_n
    assert plan_for(to92, cell).contact_knowledge.policy.peak_margin_n == to92.spiral.peak_margin_n
    assert plan_for(led, cell).contact_knowledge.policy == cell.probe


def test_the_to92s_thin_leads_stub_without_buckling_and_it_goes_in() -> None:
    """Its 12.7 mm leads buckle under the cell's default 15 N peak at the first stub; under its own
    margin no stub loads one lead past its Euler load, and the spiral finds the hole."""
    sim, recipe, plan = sim_backend("more/to92", seed=1)
    sim.connect()
    try:
        sim.move_linear(plan.feeder_pick)
        assert sim.gripper_close() and sim.held_part_insertable()
        sim.move_linear(plan.hover)
        modulus = sim._settings.contact.modulus_n_per_mm2(recipe.name)
        weakest = min(euler_load_n(pin, modulus, pin.length_mm * MM) for pin in recipe.pins)
        limit = recipe.spiral.force_threshold_n + (recipe.spiral.peak_margin_n or 0.0)
        assert limit < weakest, "the recipe's peak stays under one lead's Euler load"
        peaks = []
        for offset in spiral_offsets(recipe.spiral.tolerance_mm * MM, recipe.spiral.search_radius_mm * MM):
            attempt = plan.attempt_at(sim, plan.hover.with_position(plan.hover.position + offset[0] * plan.basis[0] + offset[1] * plan.basis[1]))
            peaks.append(attempt.contact_force_n)
            if attempt.inserted:
                break
        assert attempt.inserted, f"not inserted in {len(peaks)} attempts"
        assert sim.damaged_parts == 0 and max(peaks) <= limit + 1e-6, peaks
    finally:
        sim.disconnect()
