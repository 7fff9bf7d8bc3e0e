"""Runs a board job: one tree for every component, board after board, with one training queue."""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors import keys
from behaviors.job_tree import JobComponent, JobTree, build_job_tree
from behaviors.snapshots import SNAPSHOT_FILE, SnapshotRecorder, render_snapshot
from cell.backends import check_job_feasible, create_backend
from cell.board_records import JobProgress, board_aggregate, board_record, component_entry, latest_job_run
from cell.component_slot import ComponentSlot
from cell.configuration_cost import configuration_costs
from cell.learning import open_servo_context
from cell.records import aggregate
from cell.runner import (
    CONNECT_TIMEOUT_S,
    IDLE_TICK_S,
    RunInterrupted,
    TrainingPacer,
    disconnect_and_close,
    finish_tracking,
    recover_after_fault,
)
from cell.tracking import open_tracker
from core.backend import ChangesBoards
from core.backend_worker import BackendWorker
from core.board_job import BoardJob
from core.cell_config import CellConfig
from core.crop_log import CropLog
from core.crops import servo_views
from core.errors import BackendError, CellError
from core.geometry import MM
from core.plan import plan_for
from core.recipe import Recipe
from core.training_queue import TrainingQueue, auto_training_slots
from core.truth import CountsParts, ProvidesTruth
from core.workspace import EventLog, Workspace, component_writer, read_event_log, write_json_atomic

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class JobOptions:
    boards: int | None = None  # None: as many as the job file says
    seed: int = 0
    initial_error_mm: float = 0.0
    record_snapshots: bool = True
    learning: bool = True
    restart: bool = False  # start the job over instead of resuming its interrupted run
    world_changes: tuple[str, ...] = ()


@dataclass
class JobResult:
    run_dir: Path
    boards: list[dict[str, Any]] = field(default_factory=list)
    failed_snapshots: list[str] = field(default_factory=list)


OnComponent = Callable[[int, str, dict[str, Any]], None]
OnBoard = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class JobRunner:
    job: BoardJob
    job_path: Path
    recipes: dict[Path, Recipe]  # in job order
    cell: CellConfig  # as configured; the job's board takes the place of its `board`
    cell_path: Path
    workspace: Workspace
    options: JobOptions
    on_component: OnComponent | None = None
    on_board: OnBoard | None = None

    def run(self) -> JobResult:
        with ExitStack() as stack:
            stack.enter_context(component_writer(self.workspace.job_dir(self.job.name), "board job"))
            for recipe in sorted(self.recipes.values(), key=lambda r: r.name):  # one order: no two jobs deadlock
                stack.enter_context(component_writer(self.workspace.component_dir(recipe.name), f"board job {self.job.name}"))
            return self._run()

    def _run(self) -> JobResult:
        try:
            progress = JobProgress() if self.options.restart else latest_job_run(self.workspace.job_dir(self.job.name))
        except ValueError as exc:
            raise CellError(str(exc)) from None
        run = _JobRun(self, progress)
        try:
            run.connect()
            run.run_boards()
            run.complete()
        except KeyboardInterrupt:
            run.mark_interrupted()
            raise RunInterrupted(run.result.run_dir, len(run.result.boards), "boards") from None
        finally:
            run.close()
        return run.result


def _training_slots(cell: CellConfig, components: int) -> int:
    if cell.training_slots != "auto":
        return cell.training_slots
    if cell.training.executor != "local":
        return components  # the cluster schedules them: none waits for the controller's cores
    import torch

    return auto_training_slots(os.cpu_count() or 1, bool(torch.cuda.is_available()))


class _JobRun:
    """Everything one job run owns, from start to close."""

    def __init__(self, runner: JobRunner, progress: JobProgress) -> None:
        self.runner, self.options, job = runner, runner.options, runner.job
        self.cell = runner.cell.model_copy(update={"board": job.board})
        check_job_feasible(runner.job_path, job, runner.recipes, runner.cell, runner.cell_path)  # before anything can move
        seed = self.options.seed
        self.progress = progress if progress.resumable else JobProgress()
        total = self.options.boards if self.options.boards is not None else int(self.progress.previous.get("boards_requested", job.boards))
        self.first_board, self.total_boards = self.progress.boards_done, total
        self.slots: dict[str, ComponentSlot] = {}
        for path, recipe in runner.recipes.items():
            plan = plan_for(recipe, self.cell)
            self.slots[recipe.name] = ComponentSlot.create(recipe, path, plan, servo_views(self.cell, recipe, plan), scoped=True)
        backend = create_backend(self.cell, runner.cell_path, runner.recipes, np.random.default_rng([seed, 0, self.first_board]),
                                 self.options.world_changes, whole_board=True)
        self.approach_rng = np.random.default_rng([seed, 1, self.first_board])
        self.result = JobResult(runner.workspace.new_job_run_dir(job.name, seed))
        run_dir = self.result.run_dir
        self.events = EventLog(run_dir / "events.jsonl")
        self.crop_log = CropLog(run_dir) if self.options.record_snapshots else None
        self.queue = TrainingQueue(_training_slots(self.cell, len(self.slots)))
        self.tracker = open_tracker(self.cell.tracking, self.cell.name) if self.options.learning else None
        try:
            if self.options.learning:
                for slot in self.slots.values():
                    slot.context = open_servo_context(slot.recipe, slot.views, runner.workspace, self.events,
                                                      np.random.default_rng([seed, 2, self.first_board, len(slot.name)]),
                                                      self.crop_log, self.cell.training, self.tracker)
                    slot.context.training_queue = self.queue
        except BaseException:
            self.events.close()
            raise
        for slot in self.slots.values():
            slot.truth = backend.truth_recorder(slot.plan) if isinstance(backend, ProvidesTruth) else None
        self.worker = BackendWorker(backend)
        self.worker.start()
        components = [JobComponent(slot.recipe, slot.plan) for slot in self.slots.values()]
        self.tree: JobTree = build_job_tree(job.name, components, self.cell.safe_height_mm * MM, job.on_component_failure,
                                            learning=self.options.learning)
        self.root = self.tree.root
        self.bt = py_trees.trees.BehaviourTree(self.root)
        self.snapshot_stream: IO[str] | None = (
            (run_dir / SNAPSHOT_FILE).open("w", encoding="utf-8") if self.options.record_snapshots else None
        )
        self.records: dict[str, list[dict[str, Any]]] = {name: [] for name in self.slots}
        self.summary: dict[str, Any] = {
            "job": job.name, "job_file": str(runner.job_path), "cell": str(runner.cell_path), "backend": self.cell.backend_type,
            "profile": self.cell.profile, "tolerances": self.cell.tolerances, "seed": seed, "boards_requested": self.total_boards, "first_board": self.first_board,
            "resumed_from": str(self.progress.run_dir) if self.progress.run_dir else None,
            "initial_error_mm": self.options.initial_error_mm, "on_component_failure": job.on_component_failure,
            "components": list(self.slots), "learning": self.options.learning, "training_slots": self.queue.slots,
            "notes": {name: list(slot.context.notes) for name, slot in self.slots.items() if slot.context and slot.context.notes},
            "run_dir": str(run_dir), "complete": False, "boards": self.result.boards, "board_in_progress": None, "records": self.records,
        }
        self.pacer = TrainingPacer()
        self.wall_start = time.monotonic()

    def connect(self) -> None:
        try:
            self.worker.call(lambda b: b.connect(), timeout_s=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise BackendError(f"{self.runner.cell_path}: backend '{self.cell.backend_type}' did not connect within {CONNECT_TIMEOUT_S:.0f} s") from None
        for name, slot in self.slots.items():
            for subtree in self.tree.component_subtrees(name):
                py_trees.trees.setup(subtree, timeout=CONNECT_TIMEOUT_S, worker=self.worker, servo=slot.context)
        contexts = {name: slot.context for name, slot in self.slots.items() if slot.context is not None}
        watch = (lambda: {name: context.status() for name, context in contexts.items()}) if contexts else None
        self.recorder = SnapshotRecorder(self.root, self.snapshot_stream, watch)
        self.events.write("job_started", job=self.runner.job.name, run_dir=str(self.result.run_dir), first_board=self.first_board,
                          boards=self.total_boards, servo_enabled=[n for n, c in contexts.items() if c.servoing])
        if not isinstance(self.worker.backend, ChangesBoards):
            logger.warning("%s: this backend does not change boards itself: put the next board in the fixture between boards",
                           self.runner.cell_path)
        self.wall_start = time.monotonic()

    def run_boards(self) -> None:
        carried = self.progress.board_in_progress
        for index in range(self.first_board, self.total_boards):
            already = dict(carried["components"]) if carried and carried.get("board") == index else {}
            stopped = self.board(index, already)
            carried = None
            if stopped == "stop_job":
                self.events.write("job_stopped", reason=f"a component failed for good on board {index}", board=index)
                logger.error("board %d: a component failed for good; the job stops (on_component_failure: stop_job)", index)
                return

    # -- one board ---------------------------------------------------------------------------
    def board(self, index: int, already: dict[str, dict[str, Any]]) -> str | None:
        """Populate one board; `already`: components a resumed board carries. Returns the policy that ended it early."""
        on_board = [name for name, entry in already.items() if entry["outcome"] in ("inserted", "already_on_board")]
        if isinstance(self.worker.backend, ChangesBoards):
            self.worker.call(lambda b: b.load_board(on_board))  # type: ignore[attr-defined]
        self.events.write("board_started", board=index, already_on_board=on_board)
        offsets = {
            name: slot.begin_cycle(self.approach_rng, self.options.initial_error_mm, on_board=name in on_board)
            for name, slot in self.slots.items()
        }
        entries = {name: {**entry, "outcome": "already_on_board"} if entry["outcome"] == "inserted" else entry
                   for name, entry in already.items()}
        self.summary["board_in_progress"] = {"board": index, "components": entries}
        board_started = self.worker.call(lambda b: b.now())
        pending = [name for name in self.slots if name not in on_board]
        snapshot: dict[str, Any] = {}
        while True:
            self.bt.tick()
            snapshot = self._record_tick(index)
            for name in [n for n in pending if self._cycle_done(n)]:
                pending.remove(name)
                self._finish_component(index, name, offsets[name], snapshot)  # adds its entry to `entries`
            if self.root.status != Status.RUNNING:
                break
            self.worker.wait_for_activity(IDLE_TICK_S)
            training = any(slot.context is not None and slot.context.trainer.running for slot in self.slots.values())
            self.pacer.pace(training, self.worker.backend.now(), self.worker.pause)
        failed = self.root.status == Status.FAILURE
        policy = self.runner.job.on_component_failure
        stopped = policy if failed and policy != "skip" else None
        record = board_record(index, self.worker.call(lambda b: b.now()) - board_started, entries, list(self.slots), stopped)
        self.result.boards.append(record)
        self.summary["board_in_progress"] = None
        self.summary["board_aggregate"] = board_aggregate(self.result.boards)
        backend = self.worker.backend
        if isinstance(backend, CountsParts):
            self.summary["sim_truth"] = self.worker.call(lambda _: backend.part_counts())
        write_json_atomic(self.result.run_dir / "summary.json", self.summary)
        self.events.write("board_finished", **record)
        if self.runner.on_board is not None:
            self.runner.on_board(record)
        return stopped

    def _cycle_done(self, name: str) -> bool:
        slot = self.slots[name]
        return slot.get(keys.CYCLE_STARTED_S) is not None and self.tree.cycles[name].status in (Status.SUCCESS, Status.FAILURE)

    def _record_tick(self, index: int) -> dict[str, Any]:
        truths = {}
        for name, slot in self.slots.items():
            truth = slot.new_servo_truth(self.worker)
            if truth is not None:
                truths = {**truth, "component": name}
        return self.recorder.record(self.bt.count, index, self.worker.backend.now(), time.monotonic() - self.wall_start,
                                    {"truth": truths} if truths else None)

    def _finish_component(self, index: int, name: str, offset: np.ndarray, snapshot: dict[str, Any]) -> None:
        slot = self.slots[name]
        status = self.tree.cycles[name].status
        cycle_time = self.worker.call(lambda b: b.now()) - float(slot.get(keys.CYCLE_STARTED_S))
        record = {"board": index, **slot.record(index, status, self.worker, offset, cycle_time)}
        self.records[name].append(record)
        if record["success"] and not record["servo_used"] and record["time_s"] is not None:
            self.queue.observe_spiral_search(name, float(record["time_s"]))
        entry = component_entry(record)
        self.summary["board_in_progress"]["components"][name] = entry
        self.summary["aggregate"] = {component: aggregate(records) for component, records in self.records.items()}
        write_json_atomic(self.result.run_dir / "summary.json", self.summary)  # the record first, then the log line
        self.events.write("cycle_finished", component=name, **record)
        failed_snapshot = None
        if status == Status.FAILURE:
            failed_snapshot = render_snapshot(snapshot)
            self.result.failed_snapshots.append(failed_snapshot)
            logger.warning("board %d, %s failed: %s", index, name, record["failure_reason"])
        if self.runner.on_component is not None:
            self.runner.on_component(index, name, record)
        self._after_fault(index, name)

    def _after_fault(self, index: int, name: str) -> None:
        fault = recover_after_fault(self.worker)
        if fault is None:
            return
        where = {"board": index, "after_component": name}
        if fault.actions is not None:
            self.events.write("recovered", fault=fault.fault, actions=fault.actions, **where)
            self.summary.setdefault("recoveries", []).append({"fault": fault.fault, "actions": fault.actions, **where})
            write_json_atomic(self.result.run_dir / "summary.json", self.summary)
            return
        self.summary["fault"] = fault.fault
        write_json_atomic(self.result.run_dir / "summary.json", self.summary)
        self.events.write("job_stopped", reason=fault.fault, **where)
        raise BackendError(f"{fault.message}; the job stopped on board {index} after {name}, everything finished is recorded "
                           f"in {self.result.run_dir} (`cell run {self.runner.job_path}` resumes it)")

    # -- the end ----------------------------------------------------------------------------
    def complete(self) -> None:
        summary = self.summary
        summary["complete"] = self.first_board + len(self.result.boards) >= self.total_boards
        summary["wall_time_s"] = round(time.monotonic() - self.wall_start, 3)
        summary["board_aggregate"] = board_aggregate(self.result.boards)
        summary["configuration"] = configuration_costs(read_event_log(self.result.run_dir / "events.jsonl"))
        summary["servo"] = {
            name: {"enabled": slot.context.servoing, "model": slot.context.state.model, "val_rmse_mm": slot.context.state.val_rmse_mm,
                   "dataset_insertions": len(slot.context.dataset.insertion_ids())}
            for name, slot in self.slots.items() if slot.context is not None
        }
        write_json_atomic(self.result.run_dir / "summary.json", summary)
        self.events.write("job_finished", **summary["board_aggregate"])

    def mark_interrupted(self) -> None:
        self.summary["interrupted"] = True
        write_json_atomic(self.result.run_dir / "summary.json", self.summary)
        self.events.write("job_interrupted", boards_recorded=len(self.result.boards), board_in_progress=self.summary["board_in_progress"])

    def close(self) -> None:
        """However the job ends: the arm stops first, every running leaf is terminated, trainings stop."""
        self.worker.backend.stop()
        self.root.stop(Status.INVALID)
        self.bt.shutdown()
        for slot in self.slots.values():
            context = slot.context
            if context is not None and context.trainer.running:
                logger.warning("%s: the job ended during training; training restarts on the next run", slot.name)
                context.event("training_stopped", reason="job ended")
                context.trainer.stop()
        finish_tracking(self.tracker, [slot.context for slot in self.slots.values()])
        disconnect_and_close(self.worker, self.events, self.snapshot_stream, self.crop_log)
