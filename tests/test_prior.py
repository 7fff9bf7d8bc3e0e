"""The workspace's prior: trained on other components' data, estimated by leaving each out, used by a
component with no model of its own from its first cycle, and the start of that component's own models."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import py_trees
import pytest
from typer.testing import CliRunner

from behaviors.training_gate import TrainingGate
from cell.cli.main import app
from cell.running.learning import open_servo_context
from core.cell_config import load_cell_config
from core.crops import servo_views
from core.dataset import CropParameters, Dataset
from core.plan import plan_for
from core.prior import PriorRecord, load_prior, prior_for, save_prior
from core.recipe import Recipe, Training, load_recipe
from core.servo_state import PROVISIONAL, ServoState, next_training_at, provisional_limit_mm, training_config
from core.workspace import PRIOR_DIR, EventLog, Workspace
from models.prior import train_prior
from tests.conftest import COMPONENTS, SIM_CELL

SPANS = {"alpha": 5.0, "beta": 6.0, "gamma": 7.0}


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


def bar_crop(y: float, rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """A crop whose bright bar sits y of the crop's width right of its middle (what the network must read)."""
    crop = rng.integers(0, 40, size=(size, size, 3), dtype=np.uint8)
    column = int(round(size / 2 + y * size))
    crop[:, max(column - 3, 0):column + 3] = 220
    return crop


def synthetic_component(workspace: Path, name: str, span_mm: float, insertions: int = 3, samples: int = 6, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    dataset = Dataset(workspace / name / "dataset").open()
    crop = CropParameters(128, span_mm)
    for _ in range(insertions):
        pending = dataset.begin({"crop": crop.as_dict(), "recipe_hash": f"{name}-hash"})
        for sample in range(samples):
            for camera in ("cam_left", "cam_right"):
                y = float(rng.uniform(-0.2, 0.2))
                pending.add(sample, camera, bar_crop(y, rng), y, y * span_mm, np.zeros(3), {})
        pending.commit()
    return dataset.root


QUICK = Training(max_epochs=2, batch_size=8)


@pytest.fixture(scope="module")
def prior_workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    workspace = tmp_path_factory.mktemp("prior") / "ws"
    sources = {name: synthetic_component(workspace, name, span, seed=i) for i, (name, span) in enumerate(SPANS.items())}
    train_prior(workspace, sources, QUICK, 128, samples_per_insertion=4)
    return workspace


def copy_of(workspace: Path, tmp_path: Path) -> Path:
    target = tmp_path / "ws"
    shutil.copytree(workspace, target, symlinks=True)
    return target


def with_estimate(workspace: Path, loco_rmse_y: float) -> None:
    """The record as if every component left out had erred by `loco_rmse_y` of its crop."""
    record = load_prior(workspace)
    version = record.versions[-1]
    sources = [source.model_copy(update={"loco_rmse_y": loco_rmse_y, "loco_rmse_mm": loco_rmse_y * source.crop_span_mm})
               for source in version.sources]
    save_prior(workspace, PriorRecord(versions=[*record.versions[:-1], version.model_copy(update={"sources": sources})]))


def led() -> Recipe:
    return load_recipe(COMPONENTS / "led.yaml")


def open_context(workspace: Path, recipe: Recipe, use_prior: bool = True, tracker: object = None):  # type: ignore[no-untyped-def]
    cell = load_cell_config(SIM_CELL)
    views = servo_views(cell, recipe, plan_for(recipe, cell))
    events = EventLog(workspace / "events.jsonl")
    return open_servo_context(recipe, views, Workspace(workspace), events, np.random.default_rng(0), tracker=tracker,  # type: ignore[arg-type]
                              use_prior=use_prior)


class RecordingTracker:
    """The registry's side of `core.tracking.Tracker`, kept in lists."""

    def __init__(self) -> None:
        self.switched: list[tuple[str, Path, str]] = []

    def training_finished(self, component: str, model_dir: Path, insertions: int) -> None:
        pass

    def switched_on(self, component: str, model_dir: Path, stage: str, reason: str, figures: dict[str, object]) -> None:
        self.switched.append((component, model_dir, stage))

    def registrations(self, component: str) -> list[object]:
        return []

    def close(self, timeout_s: float) -> None:
        pass


def test_a_prior_is_judged_on_each_component_it_learnt_by_a_network_that_never_saw_it(prior_workspace: Path) -> None:
    version = load_prior(prior_workspace).current
    assert version is not None and version.version == 1
    assert version.components == list(SPANS)
    for source in version.sources:
        assert source.insertions == 3 and source.crop_span_mm == SPANS[source.component]
        assert source.loco_rmse_y is not None and 0 < source.loco_rmse_y < 1
        assert source.loco_rmse_mm == pytest.approx(source.loco_rmse_y * source.crop_span_mm, rel=1e-4)
    assert version.loco_rmse_y == max(source.loco_rmse_y or 0 for source in version.sources)
    # its estimate for a new component is the worst of them in that component's own millimetres
    recipe = led()
    assert version.estimate_mm(recipe) == pytest.approx(version.loco_rmse_y * recipe.servo.crop_span_mm)
    assert (prior_workspace / PRIOR_DIR / version.model).is_file()
    assert not list((prior_workspace / PRIOR_DIR).glob(".training-*")), "the leave-one-out networks and views are not kept"


def test_a_new_component_servoes_provisionally_with_the_prior_from_its_first_cycle(prior_workspace: Path, tmp_path: Path) -> None:
    workspace = copy_of(prior_workspace, tmp_path)
    recipe = led()
    with_estimate(workspace, 0.2 / recipe.servo.crop_span_mm)  # 0.2 mm for the LED, inside its provisional limit
    tracker = RecordingTracker()
    context = open_context(workspace, recipe, tracker=tracker)
    assert tracker.switched == [("led", workspace / "led" / "models" / "prior-v1", PROVISIONAL)]  # registered as its model
    assert context.servoing and context.state.stage == PROVISIONAL
    assert context.state.model == "models/prior-v1/model.pt" and (workspace / "led" / context.state.model).is_file()
    assert context.state.prior is not None and context.state.prior["version"] == 1
    assert context.state.val_rmse_mm == pytest.approx(0.2)
    saved = ServoState.load(workspace / "led", recipe.collection.insertions)
    assert saved.enabled and saved.history[-1]["event"] == "servo_prior"
    # the crops the LED cuts (5 mm) go through the prior, trained on 5-7 mm crops of other parts
    y = context.predictor.predict([np.zeros((128, 128, 3), dtype=np.uint8)] * 2)  # type: ignore[union-attr]
    assert y.shape == (2,) and np.all(np.isfinite(y))
    # its own first model still trains at the early point, and starts from the prior's weights
    assert next_training_at(context.state, recipe) == recipe.training.provisional_insertions
    early = training_config(context.state, recipe, context.component_dir, 3)
    assert early.init_from == str(workspace / "led" / "models/prior-v1/model.pt")
    final = training_config(context.state, recipe, context.component_dir, recipe.collection.insertions)
    assert final.init_from == early.init_from
    # a restart loads the same model through the same check
    again = open_context(workspace, recipe)
    assert again.servoing and again.state.model == context.state.model


def test_the_gate_says_it_servoes_with_the_prior_and_trains_its_own_from_it(prior_workspace: Path, tmp_path: Path) -> None:
    from tests.learning_helpers import ScriptedSupervisor

    workspace = copy_of(prior_workspace, tmp_path)
    recipe = led()
    with_estimate(workspace, 0.01)
    context = open_context(workspace, recipe)
    supervisor = ScriptedSupervisor()
    context.trainer = supervisor
    gate = TrainingGate("TrainingGate")
    gate.setup(servo=context)
    gate.tick_once()
    assert "servoing provisionally with the prior v1" in gate.feedback_message
    assert supervisor.started == []
    dataset = context.dataset
    synthetic = synthetic_component(tmp_path / "more", "led", recipe.servo.crop_span_mm, insertions=3)
    for directory in sorted((synthetic / "insertions").iterdir()):
        shutil.copytree(directory, dataset.insertions_dir / directory.name)
    dataset.forget_listing()
    gate.tick_once()
    gate.tick_once()
    assert supervisor.started == [3], gate.feedback_message
    assert supervisor.configs[0].init_from == str(workspace / "led" / "models/prior-v1/model.pt")
    assert "starting from the prior v1" in gate.feedback_message
    gate.shutdown()


@pytest.mark.parametrize("case", ["switched_off", "estimate_beyond_limit", "own_data", "other_crop_size"])
def test_no_servoing_with_the_prior_where_it_may_not_serve(prior_workspace: Path, tmp_path: Path, case: str) -> None:
    workspace = copy_of(prior_workspace, tmp_path)
    recipe = led()
    limit = provisional_limit_mm(recipe)
    with_estimate(workspace, 0.5 * limit / recipe.servo.crop_span_mm)
    if case == "estimate_beyond_limit":
        with_estimate(workspace, 1.5 * limit / recipe.servo.crop_span_mm)
    elif case == "own_data":
        recipe = recipe.model_copy(update={"name": "beta"})
    elif case == "other_crop_size":
        recipe = recipe.model_copy(update={"servo": recipe.servo.model_copy(update={"crop_size_px": 96})})
    version, servoes, why = prior_for(workspace, recipe, limit)
    assert servoes is (case == "switched_off")
    if case in ("own_data", "other_crop_size"):
        assert version is None
    else:
        assert version is not None
    if case != "switched_off":
        assert {"estimate_beyond_limit": "exceeds the provisional limit", "own_data": "trained on beta's own data",
                "other_crop_size": "on 128 px crops"}[case] in why
    if case == "other_crop_size":
        return  # the LED recipe at 96 px would cut crops its own dataset check refuses
    context = open_context(workspace, recipe, use_prior=case != "switched_off")
    assert not context.servoing
    if case == "estimate_beyond_limit":  # not good enough to servo with, still the start of its own models
        assert context.state.prior is not None and context.state.prior["servoes"] is False
        early = training_config(context.state, recipe, context.component_dir, 3)
        assert early.init_from == str(workspace / "led" / "models/prior-v1/model.pt")
        assert context.state.history[-1]["event"] == "prior_to_start_from"
    else:
        assert context.state.prior is None


def test_a_component_that_has_models_of_its_own_is_not_given_the_prior(prior_workspace: Path, tmp_path: Path) -> None:
    workspace = copy_of(prior_workspace, tmp_path)
    recipe = led()
    with_estimate(workspace, 0.01)
    state = ServoState(required_insertions=15, trained_on_insertions=10, model="models/x/model.pt", val_rmse_mm=0.3)
    (workspace / "led").mkdir()
    state.save(workspace / "led")
    context = open_context(workspace, recipe)
    assert not context.servoing and context.state.prior is None


def test_cell_prior_trains_a_new_version_and_status_names_who_servoes_with_it(prior_workspace: Path, tmp_path: Path) -> None:
    workspace = copy_of(prior_workspace, tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["prior", "--workspace", str(workspace), "--exclude", "gamma", "--samples-per-insertion", "3",
                                 "--max-minutes", "0.01"])
    assert result.exit_code == 0, result.output
    assert "without alpha" in result.output and "without beta" in result.output and "gamma" not in result.output
    record = load_prior(workspace)
    assert [v.version for v in record.versions] == [1, 2] and record.versions[-1].components == ["alpha", "beta"]
    with_estimate(workspace, 0.01)
    open_context(workspace, led())
    status = runner.invoke(app, ["status", str(workspace)], terminal_width=250)
    assert status.exit_code == 0, status.output
    led_row = next(line for line in status.output.splitlines() if line.strip("│ ").startswith("led"))
    assert "with the prior v2" in led_row
    assert "prior v2" in status.output.split("led", 1)[1] and "trained on alpha (3), beta (3)" in status.output


def test_cell_prior_without_components_to_learn_from_is_one_line(tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    synthetic_component(workspace, "alpha", 5.0, insertions=2)
    result = CliRunner().invoke(app, ["prior", "--workspace", str(workspace)])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: {workspace}: no component with at least three insertions of 128 px "
                                                  "crops to train a prior on"]


def test_an_unreadable_prior_record_is_named_and_nothing_servoes_with_it(prior_workspace: Path, tmp_path: Path) -> None:
    workspace = copy_of(prior_workspace, tmp_path)
    (workspace / PRIOR_DIR / "prior.json").write_text(json.dumps({"versions": [{"version": "x"}]}))
    version, servoes, why = prior_for(workspace, led(), 1.0)
    assert version is None and not servoes and "prior.json: unreadable prior record" in why and "`cell prior`" in why
    assert not open_context(workspace, led()).servoing


def contexts_in(workspace: Path, recipe: Recipe) -> dict[str, object]:
    return {recipe.name: open_context(workspace, recipe)}


def events_of(workspace: Path) -> list[str]:
    path = workspace / "events.jsonl"
    return [json.loads(line)["event"] for line in path.read_text().splitlines()] if path.is_file() else []


@pytest.mark.slow  # trains a prior in its own process, as a run does (some 20 s)
def test_a_run_trains_the_prior_a_new_component_wants_and_servoes_with_it_once_trained(tmp_path: Path) -> None:
    from cell.running.prior_training import PriorTraining
    from tests.conftest import wait_for

    workspace = tmp_path / "ws"
    for i, (name, span) in enumerate(list(SPANS.items())[:2]):
        synthetic_component(workspace, name, span, seed=i)
    recipe = led()
    contexts = contexts_in(workspace, recipe)
    context = contexts["led"]
    assert not context.servoing  # type: ignore[attr-defined]
    tracker = RecordingTracker()
    upkeep = PriorTraining(workspace, contexts, EventLog(workspace / "events.jsonl"), tracker)  # type: ignore[arg-type]
    upkeep.between_cycles()  # the queue lets it in at the next call, as it does a component
    upkeep.between_cycles()
    assert upkeep.running and "prior_training_started" in events_of(workspace)
    assert wait_for(lambda: upkeep._process is not None and upkeep._process.poll() is not None, timeout_s=300)
    upkeep.between_cycles()
    assert not upkeep.running
    assert "prior_trained" in events_of(workspace), (workspace / PRIOR_DIR / "training.log").read_text()
    version = load_prior(workspace).current
    assert version is not None and version.components == ["alpha", "beta"]
    assert tracker.switched[0] == ("_prior", workspace / PRIOR_DIR / "models" / "v1", "prior"), "versioned in the registry"
    if version.estimate_mm(recipe) <= provisional_limit_mm(recipe):  # type: ignore[operator]
        assert context.servoing and context.state.prior["version"] == 1  # type: ignore[attr-defined]
    else:
        assert not context.servoing  # type: ignore[attr-defined]
    upkeep.between_cycles()
    assert not upkeep.running, "the prior is up to date: nothing to train"


def test_a_component_that_goes_final_in_a_run_has_the_prior_retrained_to_know_it(prior_workspace: Path, tmp_path: Path) -> None:
    from cell.running.prior_training import PriorTraining
    from tests.learning_helpers import FixedModel

    workspace = copy_of(prior_workspace, tmp_path)
    recipe = led()
    synthetic_component(workspace, "led", recipe.servo.crop_span_mm)
    ServoState(required_insertions=10, trained_on_insertions=3, model="models/early/model.pt").save(workspace / "led")
    contexts = contexts_in(workspace, recipe)
    context = contexts["led"]
    upkeep = PriorTraining(workspace, contexts, EventLog(workspace / "events.jsonl"))  # type: ignore[arg-type]
    upkeep.between_cycles()
    upkeep.between_cycles()
    assert not upkeep.running, "no component wants a prior and none went final"
    context.state.enabled, context.state.stage, context.predictor = True, "final", FixedModel(0.0)  # type: ignore[attr-defined]
    upkeep.between_cycles()
    upkeep.between_cycles()
    assert upkeep.running
    upkeep.stop()
    assert events_of(workspace)[-2:] == ["prior_training_started", "prior_training_stopped"]


@pytest.mark.slow  # two cell runs (some 40 s)
@pytest.mark.parametrize("prior_on", [True, False])
def test_cell_run_servoes_a_new_component_with_the_prior_from_its_first_cycle_unless_switched_off(
        prior_workspace: Path, tmp_path: Path, prior_on: bool) -> None:
    import yaml

    from tests.conftest import SMALL_LEARNING, cell_command, deep_update, sim_cell_copy

    workspace = copy_of(prior_workspace, tmp_path)
    with_estimate(workspace, 0.01)
    data = deep_update(yaml.safe_load((COMPONENTS / "led.yaml").read_text()), SMALL_LEARNING)
    data["servo"]["crop_size_px"] = 128  # the prior's crops
    recipe = tmp_path / "led.yaml"
    recipe.write_text(yaml.safe_dump(data, sort_keys=False))
    cell = sim_cell_copy(tmp_path / "cell.yaml", {"learning": {"prior": prior_on}})
    summary = cell_command("run", str(recipe), "--cell", str(cell), "--insertions", "1", "--initial-error-mm", "0.3",
                           "--workspace", str(workspace), "--no-snapshots")
    [record] = summary["records"]
    assert record["servo_used"] is prior_on  # (a prior learnt from bars, not pins: where it leaves the part, the spiral takes it)
    events = [json.loads(line)["event"] for line in next((workspace / "led" / "runs").iterdir()).joinpath("events.jsonl").read_text().splitlines()]
    assert ("servo_prior" in events) is prior_on


def test_the_prior_benchmark_reads_the_first_cycles_of_a_run(tmp_path: Path) -> None:
    from benchmarks.prior import cycle_figures

    run = tmp_path / "ws" / "led" / "runs" / "20260101-000000-seed1"
    run.mkdir(parents=True)
    records = [{"servo_used": False, "success": True, "time_s": 30.0, "residual_after_servo_mm": None, "true_initial_error_mm": 0.8}] * 2
    records += [{"servo_used": True, "success": True, "time_s": 0.5, "residual_after_servo_mm": 0.04, "true_initial_error_mm": 0.6}] * 8
    records[9] = {"servo_used": True, "success": False, "time_s": None, "rejected_after_s": 9.0, "residual_after_servo_mm": 0.04,
                  "true_initial_error_mm": 0.6}  # a part that could not go in: its search until the rejection
    records += [{"servo_used": True, "success": False, "time_s": 99.0, "residual_after_servo_mm": 0.5, "true_initial_error_mm": 1.0}]
    (run / "summary.json").write_text(json.dumps({"records": records}))
    figures = cycle_figures(tmp_path / "ws", "led")
    assert figures.first_servoed_cycle == 3 and figures.servoed_of_first_5 == 3
    assert figures.start_mm_first_5 == pytest.approx(0.04) and figures.approach_mm_first_5 == pytest.approx(0.6)
    assert figures.insertion_s_first_10 == pytest.approx((2 * 30.0 + 7 * 0.5 + 9.0) / 10) and figures.inserted_of_first_10 == 9
