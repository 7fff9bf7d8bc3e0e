"""`cell evaluate` end to end on a tiny configuration: one component, two paired trials."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cell.cli.main import app
from core.cell_config import load_cell_config
from tests.conftest import SIM_CELL, cell_command
from tests.test_autonomy import TINY

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MODE_KEYS = {"insertions", "successes", "failures", "center_hits", "mean_time_s", "median_time_s", "max_time_s",
             "mean_retrospective_error_mm", "mean_residual_after_servo_mm", "mean_time_split_s", "servo_used"}


def evaluate(recipe: Path, workspace: Path, out: Path, *extra: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, [
        "evaluate", str(recipe), "--cell", str(SIM_CELL), "--trials", "2", "--workspace", str(workspace),
        "--out", str(out), "--no-snapshots", *extra,
    ])
    return result.exit_code, result.output


@pytest.mark.slow
def test_evaluate_configures_pairs_reports_and_resumes(write_recipe: Callable[..., Path], tmp_path: Path) -> None:
    recipe = write_recipe("led", TINY)
    workspace, out = tmp_path / "ws", tmp_path / "out"
    code, output = evaluate(recipe, workspace, out)
    assert code == 0, output

    report = json.loads((out / "evaluation.json").read_text())
    assert report["schema"] == 1 and report["protocol"]["trials_per_mode"] == 2
    led = report["components"]["led"]
    assert led["configuration"]["configured_now"] and led["configuration"]["collected_insertions"] == 3
    assert led["configuration"]["collection_cell_s"] > 0
    trainings = led["configuration"]["trainings"]
    assert [(t["networks"], t["extended"]) for t in trainings] == [(1, False), (2, True)], \
        "final on one network, then the recipe's second network added before the trials"
    for mode in ("no_vs", "vs", "paper_vs"):
        assert MODE_KEYS <= set(led[mode]) and MODE_KEYS <= set(report["overall"][mode])
        assert [r["index"] for r in led["records"][mode]] == [0, 1]
    assert led["vs"]["servo_used"] == 2 and led["paper_vs"]["servo_used"] == 2 and led["no_vs"]["servo_used"] == 0
    assert led["pairs_identical"] and report["overall"]["pairs_identical"] and not report["pair_mismatches"]
    for plain, servoed in zip(led["records"]["no_vs"], led["records"]["vs"], strict=True):
        assert plain["approach_offset_mm"] == servoed["approach_offset_mm"]
        assert plain["true_initial_error_mm"] == servoed["true_initial_error_mm"]
        assert servoed["servo_iterations"] and servoed["residual_after_servo_mm"] is not None
        for iteration in servoed["servo_iterations"]:
            left, right = iteration["cameras"]["cam_left"], iteration["cameras"]["cam_right"]
            assert max(left["exposed_s"], right["exposed_s"]) < min(left["received_s"], right["received_s"]), "captured together"
    for plain, paper in zip(led["records"]["no_vs"], led["records"]["paper_vs"], strict=True):
        assert plain["approach_offset_mm"] == paper["approach_offset_mm"] and plain["true_initial_error_mm"] == paper["true_initial_error_mm"]
        assert len(paper["servo_iterations"]) == 3, "the paper's Algorithm 1 takes every iteration"
        for iteration in paper["servo_iterations"]:
            left, right = iteration["cameras"]["cam_left"], iteration["cameras"]["cam_right"]
            assert left["received_s"] <= right["exposed_s"], "the paper's cameras one after the other"
    assert led["paper_vs"]["mean_time_split_s"]["capture"] > led["vs"]["mean_time_split_s"]["capture"]
    split = led["vs"]["mean_time_split_s"]
    assert split["capture"] > 0 and split["inference"] > 0 and split["motion"] > 0 and split["spiral_search"] > 0
    assert sum(split.values()) == __import__("pytest").approx(led["vs"]["mean_time_s"], abs=1e-3)
    assert report["paper"]["mean_time_s"]["no_vs"]["avg"] == 32.2

    table = (out / "evaluation.md").read_text()
    assert report["protocol"]["profile"] == "paper-2023", "every number names the hardware profile it was measured under"
    assert report["protocol"]["tolerances"] == "ideal", "and the tolerance set of the world it was measured in"
    assert "| | LED | Avg |" in table and "\n| paper-2023 vs |" in table and "\n| paper-2023 no vs |" in table
    assert "| paper vs |" in table and "ours (paper-2023), vs" in table and "(hardware profile: paper-2023; tolerance set: ideal)" in table
    assert "\n| paper-2023 paper's Algorithm 1 |" in table and "| ours (paper-2023), paper's Algorithm 1 | " in table
    assert (out / "error_vs_time.png").read_bytes()[:8] == PNG_MAGIC

    # An interrupted evaluation continues: drop the last trial of each mode and run again.
    trials = out / "trials" / "led"
    dropped = {}
    for mode in ("no_vs", "vs", "paper_vs"):
        lines = (trials / f"{mode}.jsonl").read_text().splitlines()
        dropped[mode] = json.loads(lines[-1])
        (trials / f"{mode}.jsonl").write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])  # a torn write
    runs_before = len(list((workspace / "led" / "runs").iterdir()))
    code, output = evaluate(recipe, workspace, out)
    assert code == 0, output
    assert "trial 1:" not in output
    assert all(f"led {mode} trial 2:" in output for mode in ("no_vs", "vs", "paper_vs"))
    assert len(list((workspace / "led" / "runs").iterdir())) == runs_before + 3, "no configuration, one run per mode"
    again = json.loads((out / "evaluation.json").read_text())["components"]["led"]
    assert not again["configuration"]["configured_now"]
    redone = again["records"]["no_vs"][1]
    assert redone["approach_offset_mm"] == dropped["no_vs"]["approach_offset_mm"]
    assert redone["attempts"] == dropped["no_vs"]["attempts"] and redone["true_initial_error_mm"] == dropped["no_vs"]["true_initial_error_mm"]
    # the same trial, to the clock's last digit but for the controller's own time (charged as measured)
    assert abs(redone["time_s"] - dropped["no_vs"]["time_s"]) < 0.05

    code, output = evaluate(recipe, workspace, out, "--seed", "3")
    assert code == 2 and "options.json" in output and "seed" in output


@pytest.mark.slow
def test_an_evaluation_in_a_cell_that_never_probed_the_contact_probes_it_before_its_trials(
    trained_led: tuple[Path, Path], tmp_path: Path,
) -> None:
    """Trained models evaluated in another cell: the contact learnt elsewhere is not this cell's, so a
    few spiral-only cycles learn it first, and no trial descends through the stiffest contact's band."""
    recipe, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    contact = workspace / "led" / "contact.json"
    elsewhere = {**json.loads(contact.read_text()), "cell": "another-cell"}
    contact.write_text(json.dumps(elsewhere))
    output = cell_command("evaluate", str(recipe), "--cell", str(SIM_CELL), "--workspace", str(workspace), "--out",
                          str(tmp_path / "out"), "--trials", "2", "--no-snapshots")["output"]
    report = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    servoed = report["components"]["led"]["records"]["vs"]
    first_point = [r for r in servoed if r["success"] and r["attempts"] == 1]
    assert first_point, "a trial that went in at its first attempt"
    assert all(r["time_s"] < 1.0 for r in first_point), [r["time_s"] for r in first_point]  # the 1000 N/mm band alone is ~1.4 s
    learnt = json.loads(contact.read_text())
    assert learnt["cell"] == load_cell_config(SIM_CELL).name and learnt["stiffness_n_per_m"] is not None, output
