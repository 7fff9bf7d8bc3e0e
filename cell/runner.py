"""Runs cell cycles: builds the tree, ticks it without blocking, records summaries and snapshots."""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import ServoContext
from behaviors.snapshots import SNAPSHOT_FILE, SnapshotRecorder, render_snapshot
from behaviors.tree import build_cycle_tree
from cell.backends import check_feasible, create_backend
from cell.learning import open_servo_context
from cell.records import TruthFigures, aggregate, cycle_record
from core.backend import FaultReporting, RecoversFaults, ReplayableWorld
from core.backend_worker import BackendWorker
from core.cell_config import CellConfig
from core.crops import servo_views
from core.errors import BackendError
from core.geometry import MM, sample_disc
from core.plan import plan_for
from core.recipe import Recipe
from core.truth import ProvidesTruth, TruthRecorder
from core.workspace import EventLog, Workspace, component_writer, write_json_atomic

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 120.0
CLOSE_TIMEOUT_S = 5.0
RECOVERY_TIMEOUT_S = 120.0
IDLE_TICK_S = 0.05


class RunInterrupted(Exception):
    """The operator stopped the run; every finished cycle is on disk."""

    def __init__(self, run_dir: Path, cycles: int) -> None:
        super().__init__(f"interrupted: {cycles} finished cycles recorded in {run_dir}")
        self.run_dir = run_dir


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
    until_servo_enabled: bool = False  # stop after the cycle in which servoing switched on
    world_changes: tuple[str, ...] = ()  # a simulated world's scripted changes, KIND@N (`--shift`)


@dataclass
class RunResult:
    run_dir: Path
    records: list[dict[str, Any]] = field(default_factory=list)
    failed_snapshots: list[str] = field(default_factory=list)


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
            for index in range(first, first + self.options.insertions):
                run.cycle(index)
                if self.options.until_servo_enabled and run.context is not None and run.context.servoing:
                    run.events.write("servo_enabled_stop", cycles=len(run.result.records))
                    break
            run.complete()
        except KeyboardInterrupt:
            run.mark_interrupted()
            raise RunInterrupted(run.result.run_dir, len(run.result.records)) from None
        finally:
            run.close()
        return run.result


class _Run:
    """Everything one run owns (backend worker, tree, recorders, learning context), from start to close."""

    def __init__(self, runner: CycleRunner) -> None:
        self.runner, self.options, recipe = runner, runner.options, runner.recipe
        seed = self.options.seed
        check_feasible(runner.cell, runner.cell_path, {runner.recipe_path: recipe})  # before anything can move
        self.plan = plan_for(recipe, runner.cell)
        self.views = servo_views(runner.cell, recipe, self.plan)
        backend = create_backend(runner.cell, runner.cell_path, {runner.recipe_path: recipe},
                                 np.random.default_rng([seed, 0]), self.options.world_changes)
        self.approach_rng = np.random.default_rng([seed, 1])
        self.result = RunResult(runner.workspace.new_run_dir(recipe.name, seed))
        run_dir = self.result.run_dir
        self.events = EventLog(run_dir / "events.jsonl")
        self.context: ServoContext | None = None
        if self.options.learning:
            try:
                self.context = open_servo_context(recipe, self.views, runner.workspace, self.events, np.random.default_rng([seed, 2]))
            except BaseException:
                self.events.close()
                raise
        self.truth: TruthRecorder | None = backend.truth_recorder(self.plan) if isinstance(backend, ProvidesTruth) else None
        self.worker = BackendWorker(backend)
        self.worker.start()
        self.cycle_index = 0
        self.root = build_cycle_tree(
            recipe, self.plan, runner.cell.safe_height_mm * MM, learning=self.options.learning, collect=self.options.collect,
            frame_windows=self.views.windows if self.options.record_frames else None,
            frames_directory=lambda: run_dir / "frames" / f"{self.cycle_index:04d}",
        )
        self.tree = py_trees.trees.BehaviourTree(self.root)
        self.snapshot_stream: IO[str] | None = (
            (run_dir / SNAPSHOT_FILE).open("w", encoding="utf-8") if self.options.record_snapshots else None
        )
        self.summary: dict[str, Any] = {
            "component": recipe.name, "recipe": str(runner.recipe_path), "cell": str(runner.cell_path),
            "backend": runner.cell.backend_type, "profile": runner.cell.profile, "seed": seed, "insertions_requested": self.options.insertions,
            "initial_error_mm": self.options.initial_error_mm, "insertion_tolerance_mm": recipe.insertion_tolerance_mm,
            "spiral_tolerance_mm": recipe.spiral.tolerance_mm, "learning": self.options.learning,
            "notes": list(self.context.notes) if self.context else [], "complete": False, "records": self.result.records,
        }
        self.client = py_trees.blackboard.Client(name="CycleRunner")
        for key in keys.CYCLE_KEYS_WITH_DEFAULTS:
            self.client.register_key(key, access=Access.WRITE)
        self.pacer = _TrainingPacer()
        self.wall_start = time.monotonic()

    def connect(self) -> None:
        cell_path, backend_type = self.runner.cell_path, self.runner.cell.backend_type
        try:
            self.worker.call(lambda b: b.connect(), timeout_s=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise BackendError(f"{cell_path}: backend '{backend_type}' did not connect within {CONNECT_TIMEOUT_S:.0f} s") from None
        self.tree.setup(timeout=CONNECT_TIMEOUT_S, worker=self.worker, servo=self.context)
        context, name = self.context, self.runner.recipe.name
        watch = (lambda: {name: context.status()}) if context is not None else None
        self.recorder = SnapshotRecorder(self.root, self.snapshot_stream, watch)
        self.events.write("run_started", component=name, seed=self.options.seed, run_dir=str(self.result.run_dir),
                          servo_enabled=bool(context and context.servoing))
        self.wall_start = time.monotonic()

    # -- one cycle ---------------------------------------------------------------------------
    def _begin_cycle(self, index: int) -> np.ndarray:
        """Reset the cycle's blackboard, restart a replayed world, draw the approach offset."""
        self.cycle_index = index
        for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
            self.client.set(key, default)
        if self.options.replay_seeded_cycles:
            seed, component_key = self.options.seed, zlib.crc32(self.runner.recipe.name.encode())  # components do not share trials
            self.approach_rng = np.random.default_rng([seed, 1, index, component_key])
            self._restart_world(np.random.default_rng([seed, 0, index, component_key]))
        offset = sample_disc(self.approach_rng, self.options.initial_error_mm * MM)
        self.client.set(keys.APPROACH_OFFSET, offset)
        return offset

    def _tick_until_done(self, index: int) -> dict[str, Any]:
        truth_iterations = 0
        while True:
            self.tree.tick()
            iterations = self.client.get(keys.SERVO_ITERATIONS) or []
            extra = None
            if len(iterations) != truth_iterations:
                truth_iterations = len(iterations)
                extra = self._servo_truth(iterations[-1]) if iterations else None
            snapshot = self.recorder.record(self.tree.count, index, self.worker.backend.now(),
                                            time.monotonic() - self.wall_start, extra)
            if self.root.status != Status.RUNNING:
                return snapshot
            self.worker.wait_for_activity(IDLE_TICK_S)
            if self.context is not None:
                self.pacer.pace(self.context.trainer.running, self.worker.backend.now(), self.worker.pause)

    def cycle(self, index: int) -> None:
        offset = self._begin_cycle(index)
        cycle_started = self.worker.call(lambda b: b.now())
        snapshot = self._tick_until_done(index)
        record = cycle_record(
            index, self.root.status, self.client.get, self.plan.direction, offset,
            self.worker.call(lambda b: b.now()) - cycle_started, self._truth_figures(),
        ).as_dict()
        if self.context is not None and record["collected_insertion"] is not None:
            self._write_label_truth(self.context, int(record["collected_insertion"]))
        self._finish_cycle(record, snapshot)

    def _finish_cycle(self, record: dict[str, Any], snapshot: dict[str, Any]) -> None:
        result = self.result
        result.records.append(record)
        self.summary["aggregate"] = aggregate(result.records)
        write_json_atomic(result.run_dir / "summary.json", self.summary)  # the record first, then the log line
        self.events.write("cycle_finished", **record)
        failed_snapshot = None
        if self.root.status == Status.FAILURE:
            failed_snapshot = render_snapshot(snapshot)
            result.failed_snapshots.append(failed_snapshot)
            logger.warning("cycle %d failed: %s", record["index"], record["failure_reason"])
        elif record["learning_failure"]:
            logger.warning("cycle %d: inserted, but learning failed: %s", record["index"], record["learning_failure"])
        if self.runner.on_cycle is not None:
            self.runner.on_cycle(record, failed_snapshot)
        backend = self.worker.backend
        fault = backend.fault() if isinstance(backend, FaultReporting) else None
        fault_line = fault
        if fault is not None and isinstance(backend, RecoversFaults):
            try:
                done = self.worker.call(lambda b: b.recover(), timeout_s=RECOVERY_TIMEOUT_S)  # type: ignore[attr-defined]
            except (BackendError, TimeoutError) as exc:
                logger.error("no automatic recovery: %s", exc)
                fault_line = str(exc)
            else:
                logger.warning("recovered from '%s': %s", fault, done)
                self.events.write("recovered", fault=fault, actions=done, after_cycle=record["index"])
                self.summary.setdefault("recoveries", []).append({"fault": fault, "actions": done, "after_cycle": record["index"]})
                write_json_atomic(result.run_dir / "summary.json", self.summary)
                return
        if fault is not None:
            self.summary["fault"] = fault
            write_json_atomic(result.run_dir / "summary.json", self.summary)
            self.events.write("run_stopped", reason=fault, cycles_recorded=len(result.records))
            raise BackendError(f"{fault_line}; the run stopped after {len(result.records)} cycles, all recorded in {result.run_dir}")

    # -- the simulator's truth, for the records only -------------------------------------------
    def _restart_world(self, rng: np.random.Generator) -> None:
        if not isinstance(self.worker.backend, ReplayableWorld):
            raise BackendError(
                f"{self.runner.cell_path}: backend '{self.runner.cell.backend_type}' cannot replay a seeded world; "
                "paired trials need the simulator"
            )
        self.worker.call(lambda b: b.restart_world(rng))  # type: ignore[attr-defined]

    def _truth_error(self, position: np.ndarray) -> float | None:
        truth = self.truth
        return None if truth is None else self.worker.call(lambda _: truth.error_mm(position))

    def _servo_truth(self, last: dict[str, Any]) -> dict[str, Any] | None:
        if "tcp_after_mm" not in last:
            return None
        residual = self._truth_error(np.asarray(last["tcp_after_mm"]) * MM)
        if residual is None:
            return None
        return {"truth": {"servo_iteration": last["iteration"], "residual_mm": round(residual, 5)}}

    def _truth_figures(self) -> TruthFigures:
        approach, search_start = self.client.get(keys.APPROACH_START), self.client.get(keys.SEARCH_START)
        if self.truth is None or approach is None:
            return TruthFigures()
        servoed = bool(self.client.get(keys.SERVO_ITERATIONS)) and search_start is not None
        return TruthFigures(self._truth_error(approach.position), self._truth_error(search_start.position) if servoed else None)

    def _write_label_truth(self, context: ServoContext, insertion: int) -> None:
        truth = self.truth
        if truth is None:
            return
        labels = context.dataset.labels(insertion)
        directory = context.dataset.insertions_dir / f"{insertion:06d}"
        self.worker.call(lambda _: truth.write_label_truth(directory, labels, context.crops))

    # -- the end ----------------------------------------------------------------------------
    def complete(self) -> None:
        summary, context = self.summary, self.context
        summary["complete"] = True
        summary["aggregate"] = aggregate(self.result.records)
        summary["wall_time_s"] = round(time.monotonic() - self.wall_start, 3)
        if context is not None:
            summary["servo"] = {"enabled": context.servoing, "model": context.state.model,
                                "val_rmse_mm": context.state.val_rmse_mm, "dataset_insertions": len(context.dataset.insertion_ids())}
        write_json_atomic(self.result.run_dir / "summary.json", summary)
        self.events.write("run_finished", **summary["aggregate"])

    def mark_interrupted(self) -> None:
        self.summary["interrupted"] = True
        write_json_atomic(self.result.run_dir / "summary.json", self.summary)
        self.events.write("run_interrupted", cycles_recorded=len(self.result.records))

    def close(self) -> None:
        """However the run ends (done, fault, Ctrl-C, an error): the arm stops first, every running
        leaf is terminated (py_trees' shutdown() alone would not), and nothing below can hang."""
        self.worker.backend.stop()  # thread-safe: the move in progress stops at its next poll
        self.root.stop(Status.INVALID)
        self.tree.shutdown()
        if self.context is not None and self.context.trainer.running:
            logger.warning("%s: the run ended during training; training restarts on the next run", self.runner.recipe.name)
            self.events.write("training_stopped", reason="run ended")
            self.context.trainer.stop()
        try:
            self.worker.call(lambda b: b.disconnect(), timeout_s=CLOSE_TIMEOUT_S)
        except TimeoutError:
            logger.error("the backend did not disconnect within %.0f s; leaving it behind", CLOSE_TIMEOUT_S)
        finally:
            self.worker.shutdown(timeout_s=1.0)
            self.events.close()
            if self.snapshot_stream is not None:
                self.snapshot_stream.close()


class _TrainingPacer:
    """While training runs, the simulated cell may not run ahead of the wall clock: on a real cell
    the spiral-only cycles and the training share one time base."""

    def __init__(self) -> None:
        self._anchor: tuple[float, float] | None = None

    def pace(self, training: bool, sim_now: float, sleep: Callable[[float], None]) -> None:
        if not training:
            self._anchor = None
            return
        if self._anchor is None:
            self._anchor = (sim_now, time.monotonic())
            return
        sim_elapsed = sim_now - self._anchor[0]
        wall_elapsed = time.monotonic() - self._anchor[1]
        if sim_elapsed > wall_elapsed:
            sleep(min(sim_elapsed - wall_elapsed, 0.25))
