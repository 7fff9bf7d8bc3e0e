"""One component as a run drives it: its plan and views, its learning, its share of the blackboard,
the simulator's truth about it, and the record of each of its cycles."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors import keys
from behaviors.context import ServoContext
from behaviors.scoping import cycle_client
from cell.running.records import TruthFigures, cycle_record
from core.backend_worker import BackendWorker
from core.crops import ServoViews
from core.geometry import MM, sample_disc
from core.plan import CyclePlan
from core.recipe import Recipe
from core.truth import TruthRecorder


@dataclass
class ComponentSlot:
    recipe: Recipe
    recipe_path: Path
    plan: CyclePlan
    views: ServoViews
    client: py_trees.blackboard.Client
    context: ServoContext | None = None
    truth: TruthRecorder | None = None
    _truth_iterations: int = field(default=0, repr=False)

    @classmethod
    def create(cls, recipe: Recipe, recipe_path: Path, plan: CyclePlan, views: ServoViews, scoped: bool) -> ComponentSlot:
        """`scoped`: the component shares the tree with others (a board job), so its keys live under its name."""
        name = f"Runner[{recipe.name}]" if scoped else "CycleRunner"
        return cls(recipe, recipe_path, plan, views, cycle_client(name, recipe.name if scoped else None))

    @property
    def name(self) -> str:
        return self.recipe.name

    def begin_cycle(self, rng: np.random.Generator, initial_error_mm: float, on_board: bool = False) -> np.ndarray:
        """Reset the component's cycle keys and draw its approach offset (metres, in-plane)."""
        for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
            self.client.set(key, default)
        self.client.set(keys.ON_BOARD, on_board)
        offset = sample_disc(rng, initial_error_mm * MM)
        self.client.set(keys.APPROACH_OFFSET, offset)
        self.plan.contact_knowledge.new_part()
        self._truth_iterations = 0
        return offset

    def get(self, key: str) -> Any:
        return self.client.get(key)

    # -- the simulator's truth, for the records only -------------------------------------------
    def new_servo_truth(self, worker: BackendWorker) -> dict[str, Any] | None:
        """After a servo iteration the tick has not reported yet: the residual the sim knows."""
        iterations = self.get(keys.SERVO_ITERATIONS) or []
        if len(iterations) == self._truth_iterations:
            return None
        self._truth_iterations = len(iterations)
        last = iterations[-1] if iterations else None
        if last is None or "tcp_after_mm" not in last:
            return None
        residual = self._truth_error(worker, np.asarray(last["tcp_after_mm"]) * MM)
        if residual is None:
            return None
        return {"servo_iteration": last["iteration"], "residual_mm": round(residual, 5)}

    def _truth_error(self, worker: BackendWorker, position: np.ndarray) -> float | None:
        truth = self.truth
        return None if truth is None else worker.call(lambda _: truth.error_mm(position))

    def _truth_figures(self, worker: BackendWorker) -> TruthFigures:
        approach, search_start, truth = self.get(keys.APPROACH_START), self.get(keys.SEARCH_START), self.truth
        if truth is None or approach is None:
            return TruthFigures()
        servoed = bool(self.get(keys.SERVO_ITERATIONS)) and search_start is not None
        started = (search_start if servoed else approach).position
        return TruthFigures(
            self._truth_error(worker, approach.position),
            self._truth_error(worker, search_start.position) if servoed else None,
            worker.call(lambda _: truth.part_insertable()),
            worker.call(lambda _: truth.success_region(started)),
        )

    def record(self, index: int, status: Status, worker: BackendWorker, offset_m: np.ndarray, cycle_time_s: float) -> dict[str, Any]:
        """The finished cycle's record (and, in the sim, the true labels of what it collected)."""
        record = cycle_record(
            index, status, self.get, self.plan.direction, offset_m, cycle_time_s, self._truth_figures(worker),
            self.plan.contact_knowledge.part_peaks_n,
        ).as_dict()
        if self.context is not None and record["collected_insertion"] is not None:
            self._write_label_truth(worker, self.context, int(record["collected_insertion"]))
        return record

    def _write_label_truth(self, worker: BackendWorker, context: ServoContext, insertion: int) -> None:
        truth = self.truth
        if truth is None:
            return
        labels = context.dataset.labels(insertion)
        directory = context.dataset.insertions_dir / f"{insertion:06d}"
        worker.call(lambda _: truth.write_label_truth(directory, labels, context.crops))
