"""What the centre refinement costs and how close it gets: for each component, insertions each in a fresh
simulated cell (seed 0, 1, ...): grasp, spiral search from the nominal hole, `RefineCenter` with the
recipe's settings (or the ones given), and its label origin against the simulator's true centre, the
probes it took and its cell-clock time.

Run as a script (`python benchmarks/refinement.py ...`, one JSON line per insertion) so that another
checkout's leaf can be measured the same way: `cell-bench refinement --checkout DIR` runs this file with
that checkout's modules."""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class RefinementRow:
    component: str
    setting: str
    insertions: int
    rms_mm: float
    p90_mm: float
    worst_mm: float
    probes: float  # mean per insertion
    cell_s: float  # mean per insertion


class _Counted:
    """A backend method that counts its calls."""

    def __init__(self, method: Any) -> None:
        self.method, self.calls = method, 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        return self.method(*args, **kwargs)


def _grasp(backend: Any, plan: Any) -> None:
    backend.move_linear(plan.feeder_pick)
    backend.gripper_close()
    backend.move_linear(plan.hover)


def _insertions(recipe_path: Path, cell_path: Path, count: int, steps: int | None, first_steps: int | None) -> Iterator[dict[str, Any]]:
    import py_trees
    from py_trees.common import Access, Status

    from behaviors import keys
    from behaviors.collect import RefineCenter
    from behaviors.spiral_search import SpiralSearch
    from cell.running.backends import create_backend
    from core.backend_worker import BackendWorker
    from core.cell_config import load_cell_config
    from core.plan import plan_for
    from core.recipe import load_recipe

    def run(leaf: py_trees.behaviour.Behaviour, worker: BackendWorker) -> Status:
        for _ in range(100000):
            leaf.tick_once()
            if leaf.status != Status.RUNNING:
                return leaf.status
            worker.wait_for_activity(1.0)
        raise RuntimeError(f"{leaf.name} did not finish")

    cell, recipe = load_cell_config(cell_path), load_recipe(recipe_path)
    plan = plan_for(recipe, cell)
    collection = recipe.collection
    kwargs: dict[str, Any] = {}
    if first_steps is not None or "first_steps" in inspect.signature(RefineCenter.__init__).parameters:
        kwargs["first_steps"] = first_steps if first_steps is not None else collection.refine_first_steps
    for seed in range(count):
        py_trees.blackboard.Blackboard.clear()
        cycle = py_trees.blackboard.Client(name="refinement")
        for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
            cycle.register_key(key, access=Access.WRITE)
            cycle.set(key, default)
        sim = create_backend(cell, cell_path, {recipe_path: recipe}, np.random.default_rng(seed))
        probes = _Counted(sim.attempt_insertion)
        sim.attempt_insertion = probes  # type: ignore[method-assign]
        worker = BackendWorker(sim)
        worker.start()
        try:
            worker.call(lambda b: b.connect())
            worker.call(lambda b: _grasp(b, plan))
            if not sim.held_part_insertable():  # type: ignore[attr-defined]
                continue
            cycle.set(keys.SEARCH_START, plan.hover)
            spiral = SpiralSearch("SpiralSearch", plan, recipe.spiral)
            spiral.setup(worker=worker)
            if run(spiral, worker) != Status.SUCCESS:
                continue
            probes.calls, started_s = 0, sim.now()
            leaf = RefineCenter("RefineCenter", plan, recipe.insertion_tolerance_mm, steps or collection.refine_steps, **kwargs)
            leaf.setup(worker=worker)
            if run(leaf, worker) != Status.SUCCESS:
                continue
            error = sim.truth_recorder(plan).error_mm(np.asarray(cycle.get(keys.LABEL_ORIGIN)))  # type: ignore[attr-defined]
            yield {"seed": seed, "error_mm": error, "probes": probes.calls, "cell_s": sim.now() - started_s}
        finally:
            worker.shutdown()


def measure(recipe: Path, cell: Path, count: int, steps: int | None = None, first_steps: int | None = None,
            checkout: Path = ROOT) -> RefinementRow:
    """`count` refinements of `recipe` in `cell`, with `checkout`'s leaf."""
    command = [sys.executable, str(Path(__file__).resolve()), str(recipe.resolve()), "--cell", str(cell.resolve()), "--count", str(count)]
    if steps is not None:
        command += ["--steps", str(steps)]
    if first_steps is not None:
        command += ["--first-steps", str(first_steps)]
    done = subprocess.run(command, cwd=checkout, env={**os.environ, "PYTHONPATH": str(checkout)},
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"refinement benchmark of {recipe} failed:\n{done.stderr[-2000:]}")
    results = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    errors = np.array([r["error_mm"] for r in results])
    setting = yaml.safe_dump({"steps": steps, "first_steps": first_steps}, default_flow_style=True).strip()
    return RefinementRow(
        recipe.stem, "the recipe's" if steps is None and first_steps is None else setting, len(results),
        round(float(np.sqrt(np.mean(errors**2))), 4), round(float(np.percentile(errors, 90)), 4), round(float(errors.max()), 4),
        round(statistics.mean(r["probes"] for r in results), 1), round(statistics.mean(r["cell_s"] for r in results), 2),
    )


def main() -> None:  # pragma: no cover - run by `measure` in a subprocess
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("recipe", type=Path)
    parser.add_argument("--cell", type=Path, required=True)
    parser.add_argument("--count", type=int, default=40)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--first-steps", type=int, default=None)
    args = parser.parse_args()
    for result in _insertions(args.recipe, args.cell, args.count, args.steps, args.first_steps):
        print(json.dumps(result), flush=True)


if __name__ == "__main__":  # pragma: no cover
    main()
