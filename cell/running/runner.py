"""Runs one component's cycles: builds its tree, ticks it, records each cycle; the session owns the rest."""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors.context import ServoContext
from behaviors.snapshots import render_snapshot
from behaviors.tree import build_cycle_tree
from cell.running.backends import check_feasible
from cell.running.configuration_cost import configuration_costs
from cell.running.records import RunningAggregate
from cell.running.session import RunInterrupted, RunSession, SessionPlan
from core.backend import ReplayableWorld
from core.cell_config import CellConfig
from core.errors import BackendError
from core.geometry import MM
from core.recipe import Recipe
from core.workspace import EventLog, Workspace, component_writer, read_event_log

logger = logging.getLogger(__name__)

__all__ = ["CycleRunner", "RunInterrupted", "RunOptions", "RunResult"]


@dataclass(frozen=True)
class RunOptions:
    insertions: int = 10
    seed: int = 0
    initial_error_mm: float = 0.0
    record_snapshots: bool = True
    record_frames: bool = False
    learning: bool = True
    collect: bool = True  # with learning; off: servo with the model in use, no collection or training
    replay_seeded_cycles: bool = False  # cycle i's world and approach error from (seed, i, component) alone
    first_cycle: int = 0
    until_servo_enabled: bool = False  # stop after the cycle in which the final model, with all its networks, came in
    world_changes: tuple[str, ...] = ()  # a simulated world's scripted changes, KIND@N (`--shift`)


@dataclass
class RunResult:
    run_dir: Path
    records: list[dict[str, Any]] = field(default_factory=list)


OnCycle = Callable[[dict[str, Any], str | None], None]


@dataclass(frozen=True)
class CycleRunner:
    """One `cell run`: N cycles of one component on a backend built from the cell config."""

    recipe: Recipe
    recipe_path: Path
    cell: CellConfig
    cell_path: Path
    workspace: Workspace
    options: RunOptions
    on_cycle: OnCycle | None = None

    def run(self) -> RunResult:
        with component_writer(self.workspace.component_dir(self.recipe.name), "run"):
            return self._run()

    def _run(self) -> RunResult:
        run = _Run(self)
        try:
            run.connect()
            first = self.options.first_cycle
            was_configured = run.configured
            for index in range(first, first + self.options.insertions):
                run.cycle(index)
                if self.options.until_servo_enabled and run.configured and not was_configured:
                    run.events.write("servo_enabled_stop", cycles=len(run.result.records))
                    break
                was_configured = run.configured
            run.complete()
        except KeyboardInterrupt:
            run.mark_interrupted()
            raise RunInterrupted(run.result.run_dir, len(run.result.records)) from None
        finally:
            run.close()
        return run.result


class _Run:
    """A one-component run: its cycles, one after another, over the session that owns everything else."""

    def __init__(self, runner: CycleRunner) -> None:
        self.runner, self.options, recipe = runner, runner.options, runner.recipe
        check_feasible(runner.cell, runner.cell_path, {runner.recipe_path: recipe})  # before anything can move
        self.session = RunSession(SessionPlan(
            "run", runner.cell, runner.cell_path, {runner.recipe_path: recipe}, runner.workspace,
            lambda: runner.workspace.new_run_dir(recipe.name, self.options.seed), self.options.seed, self.options.learning,
            self.options.record_snapshots, self.options.world_changes, keep_contact=not self.options.replay_seeded_cycles,
        ))
        session = self.session
        self.slot = session.slots[recipe.name]
        self.result = RunResult(session.run_dir.path)
        self.figures = RunningAggregate()  # of `result.records`, kept as they come
        self.cycle_index = 0
        self.root = build_cycle_tree(
            recipe, self.slot.plan, runner.cell.safe_height_mm * MM, learning=self.options.learning, collect=self.options.collect,
            frame_windows=self.slot.views.windows if self.options.record_frames else None,
            frames_directory=lambda: session.run_dir.frames(self.cycle_index),
        )
        session.summary.update({
            "component": recipe.name, "recipe": str(runner.recipe_path), **session.summary_header(),
            "insertions_requested": self.options.insertions,
            "initial_error_mm": self.options.initial_error_mm, "insertion_tolerance_mm": recipe.insertion_tolerance_mm,
            "spiral_tolerance_mm": recipe.spiral.tolerance_mm, "learning": self.options.learning,
            "notes": list(self.context.notes) if self.context else [], "complete": False, "records": self.result.records,
        })

    @property
    def context(self) -> ServoContext | None:
        return self.slot.context

    @property
    def configured(self) -> bool:
        return self.context is not None and self.context.configured

    @property
    def events(self) -> EventLog:
        return self.session.events

    def connect(self) -> None:
        name = self.runner.recipe.name
        self.session.connect(self.root, lambda _: [self.root], "run_started", component=name, seed=self.options.seed,
                             servo_enabled=bool(self.context and self.context.servoing))

    # -- one cycle ---------------------------------------------------------------------------
    def _begin_cycle(self, index: int) -> np.ndarray:
        """Reset the cycle's blackboard, restart a replayed world, draw the approach offset."""
        self.cycle_index = index
        if self.options.replay_seeded_cycles:
            seed, component_key = self.options.seed, zlib.crc32(self.runner.recipe.name.encode())  # components do not share trials
            self.session.approach_rng = np.random.default_rng([seed, 1, index, component_key])
            self._restart_world(np.random.default_rng([seed, 0, index, component_key]))
            self.session.restart_contact_knowledge(self.slot)  # each trial the same wherever it runs
        return self.slot.begin_cycle(self.session.approach_rng, self.options.initial_error_mm)

    def _tick_until_done(self, index: int) -> dict[str, Any]:
        while True:
            snapshot = self.session.tick(index)
            if self.root.status != Status.RUNNING:
                return snapshot
            self.session.idle()

    def cycle(self, index: int) -> None:
        offset = self._begin_cycle(index)
        session = self.session
        cycle_started = session.now()
        snapshot = self._tick_until_done(index)
        record = self.slot.record(index, self.root.status, session.worker, offset, session.now() - cycle_started)
        self._finish_cycle(record, snapshot)

    def _finish_cycle(self, record: dict[str, Any], snapshot: dict[str, Any]) -> None:
        result, session = self.result, self.session
        result.records.append(record)
        self.figures.add(record)
        session.summary["aggregate"] = self.figures.result()
        session.write_summary()  # the record first, then the log line
        session.events.write("cycle_finished", **record)
        failed_snapshot = None
        if self.root.status == Status.FAILURE:
            failed_snapshot = render_snapshot(snapshot)
            logger.warning("cycle %d failed: %s", record["index"], record["failure_reason"])
        elif record["learning_failure"]:
            logger.warning("cycle %d: inserted, but learning failed: %s", record["index"], record["learning_failure"])
        if self.runner.on_cycle is not None:
            self.runner.on_cycle(record, failed_snapshot)
        session.after_cycle(
            {"after_cycle": record["index"]}, "run_stopped",
            lambda message: f"{message}; the run stopped after {len(result.records)} cycles, all recorded in {result.run_dir}",
        )
        session.cycle_recorded()

    # -- paired trials ------------------------------------------------------------------------
    def _restart_world(self, rng: np.random.Generator) -> None:
        worker = self.session.worker
        if not isinstance(worker.backend, ReplayableWorld):
            raise BackendError(
                f"{self.runner.cell_path}: backend '{self.runner.cell.backend_type}' cannot replay a seeded world; "
                "paired trials need the simulator"
            )
        worker.call(lambda b: b.restart_world(rng))  # type: ignore[attr-defined]

    # -- the end ----------------------------------------------------------------------------
    def complete(self) -> None:
        session = self.session
        summary, context = session.summary, self.context
        summary["complete"] = True
        summary["aggregate"] = self.figures.result()
        summary["wall_time_s"] = round(session.elapsed_wall_s(), 3)
        summary["configuration"] = configuration_costs(read_event_log(session.run_dir.events), self.slot.recipe.name)
        if context is not None:
            summary["servo"] = session.servo_summary(self.slot.name)
        session.write_summary()
        session.events.write("run_finished", **summary["aggregate"])

    def mark_interrupted(self) -> None:
        self.session.mark_interrupted("run_interrupted", cycles_recorded=len(self.result.records))

    def close(self) -> None:
        self.session.close()
