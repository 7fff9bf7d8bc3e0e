"""Runs a board job: one tree for every component, board after board, with one training queue."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors import keys
from behaviors.job_tree import JobComponent, JobTree, build_job_tree
from cell.running.backends import check_job_feasible
from cell.running.board_records import JobProgress, RunningBoardAggregate, board_record, component_entry, latest_job_run
from cell.running.configuration_cost import configuration_costs
from cell.running.records import RunningAggregate
from cell.running.session import RunInterrupted, RunSession, SessionPlan
from core.backend import ChangesBoards
from core.backend_worker import BackendWorker
from core.board_job import BoardJob
from core.cell_config import CellConfig
from core.errors import CellError
from core.geometry import MM
from core.recipe import Recipe
from core.training_queue import TrainingQueue, auto_training_slots
from core.truth import CountsParts
from core.workspace import Workspace, component_writer, read_event_log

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
    boards: RunningBoardAggregate = field(default_factory=RunningBoardAggregate)  # the records: the event log's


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
    if cell.trainer.executor != "local":
        return components  # the cluster schedules them: none waits for the controller's cores
    import torch

    return auto_training_slots(os.cpu_count() or 1, bool(torch.cuda.is_available()))


class _JobRun:
    """A board job: board after board, every component in one tree, over the session that owns the rest."""

    def __init__(self, runner: JobRunner, progress: JobProgress) -> None:
        self.runner, self.options, job = runner, runner.options, runner.job
        cell = runner.cell.model_copy(update={"board": job.board})
        check_job_feasible(runner.job_path, job, runner.recipes, runner.cell, runner.cell_path)  # before anything can move
        seed = self.options.seed
        self.progress = progress if progress.resumable else JobProgress()
        total = self.options.boards if self.options.boards is not None else int(self.progress.previous.get("boards_requested", job.boards))
        self.first_board, self.total_boards = self.progress.boards_done, total
        self.queue = TrainingQueue(_training_slots(cell, len(runner.recipes)))
        self.session = RunSession(SessionPlan(
            "job", cell, runner.cell_path, runner.recipes, runner.workspace, lambda: runner.workspace.new_job_run_dir(job.name, seed),
            seed, self.options.learning, self.options.record_snapshots, self.options.world_changes,
            board_job=True, rng_key=(self.first_board,), training_queue=self.queue,
        ))
        session = self.session
        self.slots = session.slots
        self.result = JobResult(session.run_dir.path)
        components = [JobComponent(slot.recipe, slot.plan) for slot in self.slots.values()]
        self.tree: JobTree = build_job_tree(job.name, components, cell.safe_height_mm * MM, job.on_component_failure,
                                            learning=self.options.learning)
        self.root = self.tree.root
        self.aggregates = {name: RunningAggregate() for name in self.slots}  # the records themselves: the event log's
        session.summary.update({
            "job": job.name, "job_file": str(runner.job_path), **session.summary_header(),
            "boards_requested": self.total_boards, "first_board": self.first_board,
            "resumed_from": str(self.progress.run_dir) if self.progress.run_dir else None,
            "initial_error_mm": self.options.initial_error_mm, "on_component_failure": job.on_component_failure,
            "components": list(self.slots), "learning": self.options.learning, "training_slots": self.queue.slots,
            "notes": {name: list(slot.context.notes) for name, slot in self.slots.items() if slot.context and slot.context.notes},
            "run_dir": str(session.run_dir.path), "complete": False, "boards_recorded": 0, "last_board": None, "stopped_by_policy": None,
            "board_in_progress": None,
        })

    @property
    def worker(self) -> BackendWorker:
        return self.session.worker

    def connect(self) -> None:
        session = self.session
        session.connect(self.root, self.tree.component_subtrees, "job_started", job=self.runner.job.name,
                        first_board=self.first_board, boards=self.total_boards,
                        servo_enabled=[name for name, context in session.contexts.items() if context.servoing])
        if not isinstance(self.worker.backend, ChangesBoards):
            logger.warning("%s: this backend does not change boards itself: put the next board in the fixture between boards",
                           self.runner.cell_path)

    def run_boards(self) -> None:
        carried = self.progress.board_in_progress
        for index in range(self.first_board, self.total_boards):
            already = dict(carried["components"]) if carried and carried.get("board") == index else {}
            stopped = self.board(index, already)
            carried = None
            if stopped == "stop_job":
                self.session.events.write("job_stopped", reason=f"a component failed for good on board {index}", board=index)
                logger.error("board %d: a component failed for good; the job stops (on_component_failure: stop_job)", index)
                return

    # -- one board ---------------------------------------------------------------------------
    def board(self, index: int, already: dict[str, dict[str, Any]]) -> str | None:
        """Populate one board; `already`: components a resumed board carries. Returns the policy that ended it early."""
        session, summary = self.session, self.session.summary
        on_board = [name for name, entry in already.items() if entry["outcome"] in ("inserted", "already_on_board")]
        if isinstance(self.worker.backend, ChangesBoards):
            self.worker.call(lambda b: b.load_board(on_board))  # type: ignore[attr-defined]
        session.events.write("board_started", board=index, already_on_board=on_board)
        offsets = {
            name: slot.begin_cycle(session.approach_rng, self.options.initial_error_mm, on_board=name in on_board)
            for name, slot in self.slots.items()
        }
        entries = {name: {**entry, "outcome": "already_on_board"} if entry["outcome"] == "inserted" else entry
                   for name, entry in already.items()}
        summary["board_in_progress"] = {"board": index, "components": entries}
        board_started = session.now()
        pending = [name for name in self.slots if name not in on_board]
        while True:
            session.tick(index)
            for name in [n for n in pending if self._cycle_done(n)]:
                pending.remove(name)
                self._finish_component(index, name, offsets[name])  # adds its entry to `entries`
            if self.root.status != Status.RUNNING:
                break
            session.idle()
        failed = self.root.status == Status.FAILURE
        policy = self.runner.job.on_component_failure
        stopped = policy if failed and policy != "skip" else None
        record = board_record(index, session.now() - board_started, entries, list(self.slots), stopped)
        self.result.boards.add(record)
        summary.update(board_in_progress=None, boards_recorded=len(self.result.boards), last_board=record,
                       board_aggregate=self.result.boards.result())
        if stopped is not None:
            summary["stopped_by_policy"] = stopped
        backend = self.worker.backend
        if isinstance(backend, CountsParts):
            summary["sim_truth"] = self.worker.call(lambda _: backend.part_counts())
        session.write_summary()
        session.events.write("board_finished", **record)
        if self.runner.on_board is not None:
            self.runner.on_board(record)
        session.cycle_recorded()
        return stopped

    def _cycle_done(self, name: str) -> bool:
        slot = self.slots[name]
        return slot.get(keys.CYCLE_STARTED_S) is not None and self.tree.cycles[name].status in (Status.SUCCESS, Status.FAILURE)

    def _finish_component(self, index: int, name: str, offset: np.ndarray) -> None:
        session, slot = self.session, self.slots[name]
        status = self.tree.cycles[name].status
        cycle_time = session.now() - float(slot.get(keys.CYCLE_STARTED_S))
        record = {"board": index, **slot.record(index, status, self.worker, offset, cycle_time)}
        self.aggregates[name].add(record)
        if record["success"] and not record["servo_used"] and record["time_s"] is not None:
            self.queue.observe_spiral_search(name, float(record["time_s"]))
        session.summary["board_in_progress"]["components"][name] = component_entry(record)
        session.summary["aggregate"] = {component: figures.result() for component, figures in self.aggregates.items()}
        session.write_summary()  # the record first, then the log line
        session.events.write("cycle_finished", component=name, **record)
        if status == Status.FAILURE:
            logger.warning("board %d, %s failed: %s", index, name, record["failure_reason"])
        if self.runner.on_component is not None:
            self.runner.on_component(index, name, record)
        session.after_cycle(
            {"board": index, "after_component": name}, "job_stopped",
            lambda message: f"{message}; the job stopped on board {index} after {name}, everything finished is recorded "
                            f"in {self.result.run_dir} (`cell run {self.runner.job_path}` resumes it)",
        )

    # -- the end ----------------------------------------------------------------------------
    def complete(self) -> None:
        session = self.session
        summary = session.summary
        summary["complete"] = self.first_board + len(self.result.boards) >= self.total_boards
        summary["wall_time_s"] = round(session.elapsed_wall_s(), 3)
        summary["board_aggregate"] = self.result.boards.result()
        summary["configuration"] = configuration_costs(read_event_log(session.run_dir.events))
        summary["servo"] = {name: session.servo_summary(name) for name in session.contexts}
        session.write_summary()
        session.events.write("job_finished", **summary["board_aggregate"])

    def mark_interrupted(self) -> None:
        self.session.mark_interrupted("job_interrupted", boards_recorded=len(self.result.boards),
                                      board_in_progress=self.session.summary["board_in_progress"])

    def close(self) -> None:
        self.session.close()
