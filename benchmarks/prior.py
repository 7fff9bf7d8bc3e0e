"""A new component with the prior against without it, leave one component out: the prior trained on
the other components' data (`cell prior`), then the configuration benchmark's 40-cycle run and
follow-up for the component left out, from its empty directory; beside it the same component and
seed measured by `cell-bench configuration` from an empty workspace (today's gate, no prior)."""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from benchmarks.configuration import ROOT, ConfigurationResult, measure_configuration
from core.prior import load_prior
from core.recipe import load_recipe
from core.workspace import DATASET_DIR, PRIOR_DIR, RunDir, Workspace, write_json_atomic

FIRST_CYCLES = 10
EARLY_CYCLES = 5


@dataclass(frozen=True)
class CycleFigures:
    """The first cycles of a configuration's 40-cycle run, from its summary."""

    first_servoed_cycle: int | None  # 1-based
    servoed_of_first_5: int
    start_mm_first_5: float | None  # where servoing left the part, against the sim's truth, mean over the servoed of the first 5
    approach_mm_first_5: float | None  # where the arm's approach alone left it, mean over the same cycles
    insertion_s_first_10: float  # mean insertion time (servo and search, cell clock; a rejected part's search until its rejection) of the first 10 cycles
    inserted_of_first_10: int


@dataclass(frozen=True)
class PriorResult:
    component: str
    seed: int
    sources: list[str]
    prior_s: float  # `cell prior`, wall clock
    estimate_mm: float | None  # the prior's estimate for the component left out
    with_prior: ConfigurationResult
    cycles: CycleFigures
    baseline: ConfigurationResult | None
    baseline_cycles: CycleFigures | None


def cycle_figures(workspace: Path, component: str) -> CycleFigures:
    runs = sorted(Workspace(workspace).component(component).runs.iterdir())
    records = json.loads(RunDir(runs[0]).summary.read_text(encoding="utf-8"))["records"]
    servoed = [i for i, r in enumerate(records) if r.get("servo_used")]
    early = [records[i] for i in servoed if i < EARLY_CYCLES]
    starts = [float(r["residual_after_servo_mm"]) for r in early if r.get("residual_after_servo_mm") is not None]
    approaches = [float(r["true_initial_error_mm"]) for r in early if r.get("true_initial_error_mm") is not None]
    first = records[:FIRST_CYCLES]
    return CycleFigures(
        first_servoed_cycle=servoed[0] + 1 if servoed else None, servoed_of_first_5=len(early),
        start_mm_first_5=round(statistics.fmean(starts), 4) if starts else None,
        approach_mm_first_5=round(statistics.fmean(approaches), 4) if approaches else None,
        insertion_s_first_10=round(statistics.fmean(_search_s(r) for r in first), 2),
        inserted_of_first_10=sum(1 for r in first if r["success"]),
    )


def _search_s(record: dict[str, Any]) -> float:
    """A cycle's insertion time, or for a part rejected as one that cannot go in, the search until then."""
    value = record.get("time_s")
    if value is None:
        value = record.get("rejected_after_s")
    return float(value or 0.0)


def _train_prior(workspace: Path) -> float:
    command = [sys.executable, "-m", "cell.cli.main", "prior", "--workspace", str(workspace)]
    started = time.time()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return time.time() - started


def _prior_without(component: str, sources: dict[str, Path], root: Path, workspace: Path) -> float:
    """The prior on `sources` (trained once per component left out, then copied into each seed's
    workspace, as a cell would have it from before the new component came); its training's wall seconds."""
    kept = root / "priors" / component
    timing = kept / "train_s.json"
    if not timing.is_file():
        staging = root / "priors" / f"{component}-workspace"
        if staging.exists():
            shutil.rmtree(staging)
        for name, source in sources.items():
            shutil.copytree(source / name / DATASET_DIR, staging / name / DATASET_DIR)
        train_s = _train_prior(staging)
        if kept.exists():
            shutil.rmtree(kept)
        shutil.copytree(staging / PRIOR_DIR, kept / PRIOR_DIR)
        shutil.rmtree(staging)
        write_json_atomic(timing, {"train_s": round(train_s, 1)})
    shutil.copytree(kept / PRIOR_DIR, workspace / PRIOR_DIR)
    return float(json.loads(timing.read_text(encoding="utf-8"))["train_s"])


def measure_one(recipe_path: Path, sources: dict[str, Path], cell: Path, root: Path, seed: int,
                baselines: Sequence[Path]) -> PriorResult:
    """`sources`: component -> a workspace that holds its data (the component left out is not among them)."""
    recipe = load_recipe(recipe_path)
    workspace = root / "workspaces" / f"{recipe.name}-seed{seed}"
    if workspace.exists():
        shutil.rmtree(workspace)
    for component, source in sources.items():
        shutil.copytree(source / component / DATASET_DIR, workspace / component / DATASET_DIR)
    prior_s = _prior_without(recipe.name, sources, root, workspace)
    current = load_prior(workspace).current
    estimate = None if current is None else current.estimate_mm(recipe)
    result = measure_configuration(recipe_path, cell, workspace, seed)
    baseline = baseline_cycles = None
    for base in baselines:
        stored = base / "results" / f"{recipe.name}-seed{seed}.json"
        if stored.is_file():
            baseline = ConfigurationResult(**json.loads(stored.read_text(encoding="utf-8")))
            baseline_cycles = cycle_figures(base / "workspaces" / f"{recipe.name}-seed{seed}", recipe.name)
            break
    return PriorResult(recipe.name, seed, sorted(sources), round(prior_s, 1), None if estimate is None else round(estimate, 4),
                       result, cycle_figures(workspace, recipe.name), baseline, baseline_cycles)


def run_benchmark(recipes: Sequence[Path], seeds: Sequence[int], sources: dict[str, Path], cell: Path, root: Path,
                  baselines: Sequence[Path], on_result: Callable[[PriorResult], None] | None = None) -> list[PriorResult]:
    """Every (recipe, seed) not measured yet under `root/results/`; each with the prior trained on every
    source but the recipe's own component."""
    results_dir = root / "results"
    results_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for recipe_path in recipes:
        name = load_recipe(recipe_path).name
        for seed in seeds:
            path = results_dir / f"{name}-seed{seed}.json"
            if path.is_file():
                result = from_json(json.loads(path.read_text(encoding="utf-8")))
            else:
                others = {component: workspace for component, workspace in sources.items() if component != name}
                result = measure_one(recipe_path, others, cell, root, seed, baselines)
                write_json_atomic(path, asdict(result))
            results.append(result)
            if on_result is not None:
                on_result(result)
    return results


def stored_results(root: Path) -> list[PriorResult]:
    """Every result under `root/results/`, by component and seed (what the table shows, whichever call measured it)."""
    results = [from_json(json.loads(path.read_text(encoding="utf-8"))) for path in sorted((root / "results").glob("*.json"))]
    order = {name: i for i, name in enumerate(("ph", "led", "c1", "dsub", "c2"))}
    return sorted(results, key=lambda r: (order.get(r.component, len(order)), r.component, r.seed))


def from_json(data: dict[str, Any]) -> PriorResult:
    def configuration(value: dict[str, Any] | None) -> ConfigurationResult | None:
        return None if value is None else ConfigurationResult(**value)

    def cycles(value: dict[str, Any] | None) -> CycleFigures | None:
        return None if value is None else CycleFigures(**value)

    with_prior, figures = configuration(data["with_prior"]), cycles(data["cycles"])
    assert with_prior is not None and figures is not None
    return PriorResult(data["component"], data["seed"], data["sources"], data["prior_s"], data["estimate_mm"], with_prior, figures,
                       configuration(data["baseline"]), cycles(data["baseline_cycles"]))


def _pair(value: Any, base: Any, digits: int = 2) -> str:
    def shown(v: Any) -> str:
        if v is None:
            return "never" if digits >= 0 else "-"
        return f"{v:.{digits}f}" if isinstance(v, float) else str(v)

    return f"{shown(value)} / {shown(base)}"


def table(results: Sequence[PriorResult]) -> str:
    """A row per component and seed: with the prior / today's gate (no prior)."""
    lines = ["| component | seed | prior: trained on (estimate mm) | first servoed cycle | servoed of the first 5 | "
             "servoed start of those, vs truth (mm) | their approach alone (mm) | first 10 cycles' insertion (s) | "
             "inserted of the first 10 | final (s) | final model vs truth (mm) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        base, bc = r.baseline, r.baseline_cycles
        c = r.cycles
        lines.append("| " + " | ".join([
            r.component, str(r.seed), f"{', '.join(r.sources)} ({'-' if r.estimate_mm is None else f'{r.estimate_mm:.3f}'})",
            _pair(c.first_servoed_cycle, None if bc is None else bc.first_servoed_cycle),
            _pair(c.servoed_of_first_5, None if bc is None else bc.servoed_of_first_5),
            _pair(c.start_mm_first_5, None if bc is None else bc.start_mm_first_5, 3),
            _pair(c.approach_mm_first_5, None if bc is None else bc.approach_mm_first_5, 3),
            _pair(c.insertion_s_first_10, None if bc is None else bc.insertion_s_first_10),
            _pair(c.inserted_of_first_10, None if bc is None else bc.inserted_of_first_10),
            _pair(r.with_prior.final_s, None if base is None else base.final_s, 0),
            _pair(r.with_prior.final_truth_mm, None if base is None else base.final_truth_mm, 4),
        ]) + " |")
    return "\n".join(lines)


def summary(results: Sequence[PriorResult]) -> str:
    """Against the issue's targets: first cycle servoed, a third of the first 10 cycles' time, final no later nor worse."""
    first = sum(1 for r in results if r.cycles.first_servoed_cycle == 1)
    ratios = [r.cycles.insertion_s_first_10 / r.baseline_cycles.insertion_s_first_10 for r in results
              if r.baseline_cycles is not None and r.baseline_cycles.insertion_s_first_10 > 0]
    ratio = f"{statistics.median(ratios):.2f} median, {max(ratios):.2f} worst" if ratios else "-"
    return (f"First servoed cycle is the first in {first} of {len(results)} runs; the first 10 cycles' mean insertion time "
            f"with the prior over without it: {ratio}.")
