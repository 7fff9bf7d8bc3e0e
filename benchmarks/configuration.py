"""How long a new component takes to configure itself, and how good what it learns is, over seeds:
the README's run (`cell run RECIPE --insertions 40 --initial-error-mm 1.0 --seed S`) from an empty
workspace, as a user starts it, then 10 more cycles on what it learnt. One result file per
(component, seed), so an interrupted benchmark goes on where it stopped."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from core.recipe import Recipe, load_recipe
from core.training import CHECKPOINT
from core.workspace import METRICS_FILE, RunDir, Workspace, read_event_log, write_json_atomic

ROOT = Path(__file__).resolve().parents[1]
RUN_CYCLES = 40
APPROACH_ERROR_MM = 1.0
FOLLOW_UP_CYCLES = 10
FOLLOW_UP_SEED_OFFSET = 1000  # the follow-up's boards are not the configuration's


@dataclass(frozen=True)
class ConfigurationResult:
    component: str
    seed: int
    wall_s: float  # the 40-cycle command, start to exit
    provisional_s: float | None  # from the command's start: servoing provisionally
    final_s: float | None  # ... servoing with a model that passed the threshold
    early_val_mm: float | None  # the early model's held-out error against the labels
    early_truth_mm: float | None  # ... against the simulator's truth
    final_val_mm: float | None
    final_truth_mm: float | None
    final_gap: float | None  # held-out over training error at the best epoch (mean over the ensemble's networks)
    last_val_mm: float | None  # the last model trained in the 40 cycles (the final one, or the best try)
    last_truth_mm: float | None
    trainings: int
    insertions_collected: int
    follow_up_first_point: int | None  # of the follow-up's servoed cycles, inserted at the first point
    follow_up_servoed: int | None
    collect_s: float | None = None  # cell clock a collected insertion took to collect (its collect phase), mean over them
    label_noise_mm: float | None = None  # each collected label against the simulator's truth (where the tool really was), RMS
    # the run's own configuration cost, where it got a final model: its collecting cycles on the cell clock and its
    # trainings until the final one on the wall clock (the summary's `configuration`)
    configuration_s: float | None = None


def _cell_run(recipe: Path, cell: Path, workspace: Path, cycles: int, seed: int, approach_mm: float) -> float:
    command = [sys.executable, "-m", "cell.cli.main", "run", str(recipe), "--cell", str(cell), "--workspace", str(workspace),
               "--insertions", str(cycles), "--initial-error-mm", str(approach_mm), "--seed", str(seed), "--no-snapshots"]
    started = time.time()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return started


def _gap(metrics: dict[str, Any]) -> float | None:
    """Held-out over training RMSE at the epoch each network kept (its last, or its best where the
    training kept that: `training.keep_epoch`; the training RMSE is the epoch's running mean over
    augmented batches), averaged over the ensemble's networks."""
    keep = metrics.get("config", {}).get("training", {}).get("keep_epoch", "best")
    best: dict[int, dict[str, Any]] = {}
    for entry in metrics.get("history", []):
        member = int(entry.get("member", 0))
        if member not in best or keep == "last" or entry["val_rmse_y"] < best[member]["val_rmse_y"]:
            best[member] = entry
    ratios = [entry["val_rmse_y"] / entry["train_rmse_y"] for entry in best.values() if entry["train_rmse_y"] > 0]
    return round(statistics.fmean(ratios), 2) if ratios else None


def _model_figures(component_dir: Path, model_dir: Path, recipe: Recipe) -> tuple[float, float | None, float | None]:
    from cell.running.model_report import evaluate_checkpoint

    metrics = json.loads((model_dir / METRICS_FILE).read_text(encoding="utf-8"))
    report = evaluate_checkpoint(component_dir, model_dir / CHECKPOINT, recipe)
    truth = report.get("rmse_vs_truth_mm")
    return round(float(metrics["val_rmse_mm"]), 4), None if truth is None else round(float(truth), 4), _gap(metrics)


def collection_figures(workspace: Path, component: str) -> tuple[float | None, float | None]:
    """The 40-cycle run's collection: mean cell seconds of a collected insertion's collect phase, and
    the RMS of its labels against the simulator's truth (None where there is none)."""
    from core.dataset import Dataset
    from sim.recording import TRUTH_FILE

    runs = sorted(Workspace(workspace).component(component).runs.iterdir())
    if not runs:
        return None, None
    records = json.loads(RunDir(runs[0]).summary.read_text(encoding="utf-8"))["records"]
    spans = [float(r["phase_s"].get("collect", 0.0)) for r in records if r.get("collected_insertion") is not None]
    dataset = Dataset(Workspace(workspace).component(component).dataset)
    errors = []
    for insertion in dataset.insertion_ids():
        truth_file = dataset.insertions_dir / f"{insertion:06d}" / TRUTH_FILE
        if not truth_file.is_file():
            continue
        truth = json.loads(truth_file.read_text(encoding="utf-8"))["samples"]
        labels = dataset.labels(insertion)["samples"]
        errors += [label["q_mm"] - true["q_true_mm"] for label, true in zip(labels, truth, strict=True)]
    noise = round(statistics.fmean(e * e for e in errors) ** 0.5, 4) if errors else None
    return (round(statistics.fmean(spans), 2) if spans else None), noise


def configuration_s(workspace: Path, component: str) -> float | None:
    """The 40-cycle run's collecting cycles (cell clock) plus its trainings until the final model (wall clock);
    None without a final model."""
    runs = sorted(Workspace(workspace).component(component).runs.iterdir())
    if not runs:
        return None
    cost = json.loads(RunDir(runs[0]).summary.read_text(encoding="utf-8")).get("configuration", {}).get(component)
    if not cost or not cost.get("final"):
        return None
    return round(float(cost["collection_cell_s"]) + float(cost["training_wall_s"]), 1)


def configure_one(recipe_path: Path, cell: Path, root: Path, seed: int) -> ConfigurationResult:
    recipe = load_recipe(recipe_path)
    workspace = root / f"{recipe.name}-seed{seed}"
    if workspace.exists() and any(workspace.iterdir()):
        raise RuntimeError(f"{workspace}: not empty; remove it to measure this configuration again")
    return measure_configuration(recipe_path, cell, workspace, seed)


def measure_configuration(recipe_path: Path, cell: Path, workspace: Path, seed: int) -> ConfigurationResult:
    """The 40-cycle run and its follow-up in `workspace`, whose component directory must be empty
    (the workspace may hold other components, and their prior)."""
    recipe = load_recipe(recipe_path)
    own = Workspace(workspace).component_dir(recipe.name)
    if own.exists() and any(own.iterdir()):
        raise RuntimeError(f"{own}: not empty; remove it to measure this configuration again")
    started = _cell_run(recipe_path, cell, workspace, RUN_CYCLES, seed, APPROACH_ERROR_MM)
    wall_s = time.time() - started
    component_dir = Workspace(workspace).component_dir(recipe.name)
    run_dir = sorted(Workspace(workspace).component(recipe.name).runs.iterdir())[-1]
    events = read_event_log(RunDir(run_dir).events)
    first = {"servo_provisional": next((e for e in events if e["event"] == "servo_provisional"), None),
             # final by its held-out bound, or confirmed final by its servoed insertions
             "servo_enabled": next((e for e in events if e["event"] in ("servo_enabled", "servo_confirmed")), None)}
    trained = [Path(e["model_dir"]) for e in events if e["event"] == "training_started"]
    trained = [path for path in trained if (path / METRICS_FILE).is_file()]
    early = _model_figures(component_dir, trained[0], recipe) if trained else (None, None, None)
    final_event = first["servo_enabled"]
    final = _model_figures(component_dir, Path(final_event["model_dir"]), recipe) if final_event else (None, None, None)
    last = _model_figures(component_dir, trained[-1], recipe) if trained else (None, None, None)
    follow_first = follow_servoed = None
    if final_event is not None:
        _cell_run(recipe_path, cell, workspace, FOLLOW_UP_CYCLES, seed + FOLLOW_UP_SEED_OFFSET, APPROACH_ERROR_MM)
        follow_dir = sorted(Workspace(workspace).component(recipe.name).runs.iterdir())[-1]
        records = json.loads(RunDir(follow_dir).summary.read_text(encoding="utf-8"))["records"]
        servoed = [r for r in records if r["servo_used"]]
        follow_servoed = len(servoed)
        follow_first = sum(1 for r in servoed if r["success"] and r["attempts"] == 1)
    return ConfigurationResult(
        recipe.name, seed, round(wall_s, 1),
        None if first["servo_provisional"] is None else round(first["servo_provisional"]["wall_time"] - started, 1),
        None if final_event is None else round(final_event["wall_time"] - started, 1),
        early[0], early[1], final[0], final[1], final[2], last[0], last[1], len(trained),
        sum(1 for e in events if e["event"] == "insertion_collected"), follow_first, follow_servoed,
        *collection_figures(workspace, recipe.name), configuration_s(workspace, recipe.name),
    )


def run_benchmark(recipes: Sequence[Path], seeds: Sequence[int], cell: Path, root: Path,
                  on_result: Callable[[ConfigurationResult], None] | None = None) -> list[ConfigurationResult]:
    """Every (recipe, seed) not measured yet under `root/results/`, one after another."""
    results_dir = root / "results"
    results_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for recipe_path in recipes:
        name = load_recipe(recipe_path).name
        for seed in seeds:
            path = results_dir / f"{name}-seed{seed}.json"
            if path.is_file():
                result = ConfigurationResult(**json.loads(path.read_text(encoding="utf-8")))
                workspace = root / "workspaces" / f"{name}-seed{seed}"
                if (result.collect_s is None or result.configuration_s is None) and workspace.is_dir():
                    collect_s, label_noise_mm = collection_figures(workspace, name)  # measured before these were: from what it kept
                    result = replace(result, collect_s=collect_s, label_noise_mm=label_noise_mm,
                                     configuration_s=configuration_s(workspace, name))
                    write_json_atomic(path, asdict(result))
            else:
                result = configure_one(recipe_path, cell, root / "workspaces", seed)
                write_json_atomic(path, asdict(result))
            results.append(result)
            if on_result is not None:
                on_result(result)
    return results


def _median_worst(values: list[float | None], worse: Callable[[list[float]], float], digits: int) -> str:
    known = [v for v in values if v is not None]
    missing = len(values) - len(known)
    if not known:
        return "never"
    def shown(value: float) -> str:
        return f"{value:.{digits}f}"

    text = f"{shown(statistics.median(known))} / {shown(worse(known))}"
    return text + (f" (never in {missing})" if missing else "")


def table(results: Sequence[ConfigurationResult]) -> str:
    """Per component: the median and the worst seed of each figure (`never`: no seed reached it)."""
    lines = ["| component | seeds | provisional (s) | final (s) | final model vs truth (mm) | held-out vs labels (mm) | "
             "train/held-out gap | first point after (of servoed) | trainings | collection (s an insertion) | label noise (mm) | "
             "configuration (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for component in sorted({r.component for r in results}):
        rows = [r for r in results if r.component == component]
        first_points = [r.follow_up_first_point / r.follow_up_servoed if r.follow_up_first_point is not None and r.follow_up_servoed
                        else None for r in rows]
        lines.append("| " + " | ".join([
            component, ", ".join(str(r.seed) for r in rows),
            _median_worst([r.provisional_s for r in rows], max, 0),
            _median_worst([r.final_s for r in rows], max, 0),
            _median_worst([r.final_truth_mm if r.final_truth_mm is not None else r.last_truth_mm for r in rows], max, 4),
            _median_worst([r.final_val_mm if r.final_val_mm is not None else r.last_val_mm for r in rows], max, 4),
            _median_worst([r.final_gap for r in rows], max, 1),
            _median_worst(first_points, min, 2),
            _median_worst([float(r.trainings) for r in rows], max, 0),
            _median_worst([r.collect_s for r in rows], max, 1),
            _median_worst([r.label_noise_mm for r in rows], max, 4),
            _median_worst([r.configuration_s for r in rows], max, 0),
        ]) + " |")
    return "\n".join(lines)
