"""The gate's confidence on real data that is hard for it: held-out insertions under a lighting that
no training insertion shares (the cell's lamp has failed), against held-out insertions like the rest
(the real simulator, the real training)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from core.error_estimate import Cluster
from core.recipe import load_recipe
from core.servo_state import ServoState, held_out_of, judge_training
from core.training import TrainingOutcome, train_config_for
from core.workspace import DATASET_DIR
from models.loading import load_for_recipe
from models.train import train
from tests.conftest import SIM_CELL, cell_command

pytestmark = pytest.mark.slow


def test_held_out_insertions_under_a_lighting_no_training_insertion_shares_widen_the_bound_that_decides_final(
    trained_led: tuple[Path, Path], tmp_path: Path,
) -> None:
    recipe_path, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    component = workspace / "led"
    (component / "servo.json").unlink()  # no model: the cell collects again
    shutil.rmtree(component / "models")
    data = json.loads(json.dumps(load_recipe(recipe_path).model_dump(mode="json")))
    data["collection"]["insertions"] = 8
    data["training"].update(provisional_insertions=None, final_confidence=0.9, validation_insertions=2)
    more = tmp_path / "led.yaml"
    more.write_text(json.dumps(data))
    cell_command("run", str(more), "--cell", str(SIM_CELL), "--insertions", "2", "--initial-error-mm", "0.3", "--seed", "7",
                 "--shift", "lighting@0", "--workspace", str(workspace), "--no-snapshots")
    recipe = load_recipe(more)
    dataset = component / DATASET_DIR
    assert len(list((dataset / "insertions").iterdir())) == 8, "two insertions under the failed lamp"

    first_six = tmp_path / "first-six"
    shutil.copytree(dataset, first_six)
    for insertion in ("000006", "000007"):
        shutil.rmtree(first_six / "insertions" / insertion)

    def judged(name: str, data: Path, validation_from: int | None) -> tuple[str, dict[str, Any]]:
        config = train_config_for(recipe, validation_from=validation_from, validation_insertions=2)
        out = component / "models" / name
        metrics = train(data, out, config)
        state = ServoState(required_insertions=8)
        decision = judge_training(state, component, recipe, 8, TrainingOutcome(True, out, metrics, ""), load_for_recipe)
        estimate = held_out_of(metrics, recipe)
        assert estimate is not None and estimate.upper_mm is not None
        clusters = [Cluster.of(c) for c in metrics["val_clusters"]]
        return decision.outcome, {"rmse": estimate.rmse_mm, "upper": estimate.upper_mm, "why": state.history[-1]["why"],
                                  "held_out": sorted({c.insertion for c in clusters})}

    hard, hard_figures = judged("lamp-failed-held-out", dataset, validation_from=6)
    assert hard_figures["held_out"] == [6, 7]
    like, like_figures = judged("like-the-rest-held-out", first_six, validation_from=None)
    assert like == "enabled", like_figures
    # Under the failed lamp the same training is worse, and the gate knows it: a wider bound. Whether
    # that bound crosses the threshold depends on the draw (measured: figures 0.154-0.197 mm, bounds
    # 0.175-0.227 mm against 0.2 mm); the gate must go final exactly when it is inside, and never on a
    # figure inside the threshold whose bound is not.
    assert hard_figures["rmse"] > like_figures["rmse"] and hard_figures["upper"] > like_figures["upper"], (hard_figures, like_figures)
    threshold = recipe.training.rmse_threshold_mm
    assert (hard == "enabled") == (hard_figures["upper"] <= threshold), hard_figures
    if hard_figures["rmse"] <= threshold < hard_figures["upper"]:
        assert hard == "provisional" and "not with 95% confidence" in hard_figures["why"], hard_figures
