"""Runs cell cycles: builds the tree, ticks it without blocking, records summaries and snapshots."""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors.context import ServoContext
from behaviors.snapshots import SNAPSHOT_FILE, SnapshotRecorder, render_snapshot
from behaviors.tree import build_cycle_tree
from cell.backends import check_feasible, create_backend
from cell.component_slot import ComponentSlot
from cell.configuration_cost import configuration_costs
from cell.learning import open_servo_context
from cell.records import aggregate
from cell.tracking import open_tracker
from core.backend import FaultReporting, RecoversFaults, ReplayableWorld
from core.backend_worker import BackendWorker
from core.cell_config import CellConfig
from core.crop_log import CropLog
from core.crops import servo_views
from core.errors import BackendError
from core.geometry import MM
from core.plan import plan_for
from core.recipe import Recipe
from core.tracking import Tracker
from core.truth import ProvidesTruth
from core.workspace import EventLog, Workspace, component_writer, read_event_log, write_json_atomic

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 120.0
CLOSE_TIMEOUT_S = 5.0
TRACKER_CLOSE_S = 30.0  # the registry's last answers, before the run's logs close
RECOVERY_TIMEOUT_S = 120.0
IDLE_TICK_S = 0.05


class RunInterrupted(Exception):
    """The operator stopped the run; every finished cycle is on disk."""

    def __init__(self, run_dir: Path, finished: int, unit: str = "cycles") -> None:
        super().__init__(f"interrupted: {finished} finished {unit} recorded in {run_dir}")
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
    until_servo_enabled: bool = False  # stop after a cycle in which servoing switched on with a final model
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
            was_final = run.final
            for index in range(first, first + self.options.insertions):
                run.cycle(index)
                if self.options.until_servo_enabled and run.final and not was_final:
                    run.events.write("servo_enabled_stop", cycles=len(run.result.records))
                    break
                was_final = run.final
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
        plan = plan_for(recipe, runner.cell)
        views = servo_views(runner.cell, recipe, plan)
        self.slot = ComponentSlot.create(recipe, runner.recipe_path, plan, views, scoped=False)
        backend = create_backend(runner.cell, runner.cell_path, {runner.recipe_path: recipe},
                                 np.random.default_rng([seed, 0]), self.options.world_changes)
        self.approach_rng = np.random.default_rng([seed, 1])
        self.result = RunResult(runner.workspace.new_run_dir(recipe.name, seed))
        run_dir = self.result.run_dir
        self.events = EventLog(run_dir / "events.jsonl")
        self.crop_log = CropLog(run_dir) if self.options.record_snapshots else None
        self.tracker = open_tracker(runner.cell.tracking, runner.cell.name) if self.options.learning else None
        if self.options.learning:
            try:
                self.slot.context = open_servo_context(recipe, views, runner.workspace, self.events, np.random.default_rng([seed, 2]),
                                                       self.crop_log, runner.cell.training, self.tracker)
            except BaseException:
                self.events.close()
                raise
        self.slot.truth = backend.truth_recorder(plan) if isinstance(backend, ProvidesTruth) else None
        self.worker = BackendWorker(backend)
        self.worker.start()
        self.cycle_index = 0
        self.root = build_cycle_tree(
            recipe, plan, runner.cell.safe_height_mm * MM, learning=self.options.learning, collect=self.options.collect,
            frame_windows=views.windows if self.options.record_frames else None,
            frames_directory=lambda: run_dir / "frames" / f"{self.cycle_index:04d}",
        )
        self.tree = py_trees.trees.BehaviourTree(self.root)
        self.snapshot_stream: IO[str] | None = (
            (run_dir / SNAPSHOT_FILE).open("w", encoding="utf-8") if self.options.record_snapshots else None
        )
        self.summary: dict[str, Any] = {
            "component": recipe.name, "recipe": str(runner.recipe_path), "cell": str(runner.cell_path),
            "backend": runner.cell.backend_type, "profile": runner.cell.profile, "tolerances": runner.cell.tolerances, "seed": seed, "insertions_requested": self.options.insertions,
            "initial_error_mm": self.options.initial_error_mm, "insertion_tolerance_mm": recipe.insertion_tolerance_mm,
            "spiral_tolerance_mm": recipe.spiral.tolerance_mm, "learning": self.options.learning,
            "notes": list(self.context.notes) if self.context else [], "complete": False, "records": self.result.records,
        }
        self.pacer = TrainingPacer()
        self.wall_start = time.monotonic()

    @property
    def context(self) -> ServoContext | None:
        return self.slot.context

    @property
    def final(self) -> bool:
        return self.context is not None and self.context.final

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
        if self.options.replay_seeded_cycles:
            seed, component_key = self.options.seed, zlib.crc32(self.runner.recipe.name.encode())  # components do not share trials
            self.approach_rng = np.random.default_rng([seed, 1, index, component_key])
            self._restart_world(np.random.default_rng([seed, 0, index, component_key]))
        return self.slot.begin_cycle(self.approach_rng, self.options.initial_error_mm)

    def _tick_until_done(self, index: int) -> dict[str, Any]:
        while True:
            self.tree.tick()
            truth = self.slot.new_servo_truth(self.worker)
            snapshot = self.recorder.record(self.tree.count, index, self.worker.backend.now(),
                                            time.monotonic() - self.wall_start, None if truth is None else {"truth": truth})
            if self.root.status != Status.RUNNING:
                return snapshot
            self.worker.wait_for_activity(IDLE_TICK_S)
            if self.context is not None:
                self.pacer.pace(self.context.trainer.running, self.worker.backend.now(), self.worker.pause)

    def cycle(self, index: int) -> None:
        offset = self._begin_cycle(index)
        cycle_started = self.worker.call(lambda b: b.now())
        snapshot = self._tick_until_done(index)
        record = self.slot.record(index, self.root.status, self.worker, offset, self.worker.call(lambda b: b.now()) - cycle_started)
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
        fault = recover_after_fault(self.worker)
        if fault is None:
            return
        if fault.actions is not None:
            self.events.write("recovered", fault=fault.fault, actions=fault.actions, after_cycle=record["index"])
            self.summary.setdefault("recoveries", []).append({"fault": fault.fault, "actions": fault.actions, "after_cycle": record["index"]})
            write_json_atomic(result.run_dir / "summary.json", self.summary)
            return
        self.summary["fault"] = fault.fault
        write_json_atomic(result.run_dir / "summary.json", self.summary)
        self.events.write("run_stopped", reason=fault.fault, cycles_recorded=len(result.records))
        raise BackendError(f"{fault.message}; the run stopped after {len(result.records)} cycles, all recorded in {result.run_dir}")

    # -- paired trials ------------------------------------------------------------------------
    def _restart_world(self, rng: np.random.Generator) -> None:
        if not isinstance(self.worker.backend, ReplayableWorld):
            raise BackendError(
                f"{self.runner.cell_path}: backend '{self.runner.cell.backend_type}' cannot replay a seeded world; "
                "paired trials need the simulator"
            )
        self.worker.call(lambda b: b.restart_world(rng))  # type: ignore[attr-defined]

    # -- the end ----------------------------------------------------------------------------
    def complete(self) -> None:
        summary, context = self.summary, self.context
        summary["complete"] = True
        summary["aggregate"] = aggregate(self.result.records)
        summary["wall_time_s"] = round(time.monotonic() - self.wall_start, 3)
        summary["configuration"] = configuration_costs(read_event_log(self.result.run_dir / "events.jsonl"), self.slot.recipe.name)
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
        finish_tracking(self.tracker, [self.context])
        disconnect_and_close(self.worker, self.events, self.snapshot_stream, self.crop_log)


def finish_tracking(tracker: Tracker | None, contexts: Iterable[ServoContext | None]) -> None:
    """The end of a run's tracking: what is queued gets TRACKER_CLOSE_S, and the registrations that
    came back are kept in each component's state."""
    if tracker is None:
        return
    tracker.close(TRACKER_CLOSE_S)
    for context in contexts:
        if context is not None:
            context.take_registrations()


def disconnect_and_close(
    worker: BackendWorker, events: EventLog, snapshot_stream: IO[str] | None, crop_log: CropLog | None = None
) -> None:
    """The end of every run: the backend disconnects (or is left behind after CLOSE_TIMEOUT_S), its
    worker ends, and the logs are closed whatever happened."""
    try:
        worker.call(lambda b: b.disconnect(), timeout_s=CLOSE_TIMEOUT_S)
    except TimeoutError:
        logger.error("the backend did not disconnect within %.0f s; leaving it behind", CLOSE_TIMEOUT_S)
    finally:
        worker.shutdown(timeout_s=1.0)
        events.close()
        if snapshot_stream is not None:
            snapshot_stream.close()
        if crop_log is not None:
            crop_log.close()


@dataclass(frozen=True)
class FaultOutcome:
    fault: str
    actions: str | None  # what the automatic recovery did; None: the cell cannot go on
    message: str


def recover_after_fault(worker: BackendWorker) -> FaultOutcome | None:
    """After a cycle: None when the cell is fine; else the fault, and what recovered it if anything did."""
    backend = worker.backend
    fault = backend.fault() if isinstance(backend, FaultReporting) else None
    if fault is None:
        return None
    if not isinstance(backend, RecoversFaults):
        return FaultOutcome(fault, None, fault)
    try:
        done = worker.call(lambda b: b.recover(), timeout_s=RECOVERY_TIMEOUT_S)  # type: ignore[attr-defined]
    except (BackendError, TimeoutError) as exc:
        logger.error("no automatic recovery: %s", exc)
        return FaultOutcome(fault, None, str(exc))
    logger.warning("recovered from '%s': %s", fault, done)
    return FaultOutcome(fault, str(done), fault)


class TrainingPacer:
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
