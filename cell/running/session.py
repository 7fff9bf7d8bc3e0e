"""What every run owns, from its set-up to its close: the components' slots and learning, the backend
and its worker, the run directory's logs, the tracker, the tree and its snapshots, the summary, the
fault handling and the pacing. A one-component run (`cell run RECIPE`, `cell evaluate`) and a board
job both drive their cycles through one of these; only what a cycle or a board is differs."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from behaviors.context import ServoContext
from behaviors.snapshots import SnapshotRecorder
from cell.running.backends import create_backend
from cell.running.component_slot import ComponentSlot
from cell.running.learning import open_servo_context
from cell.running.prior_training import PriorTraining
from cell.running.tracking import open_tracker
from core.backend import FaultReporting, RecoversFaults
from core.backend_worker import BackendWorker
from core.cell_config import CellConfig
from core.crop_log import CropLog
from core.crops import servo_views
from core.errors import BackendError, DiskSpaceError
from core.plan import CyclePlan, plan_for
from core.recipe import Recipe
from core.retention import MB, archive_running, check_free_disk, directory_bytes, enforce, policy_of
from core.tracking import Tracker
from core.training_queue import TrainingQueue
from core.truth import ProvidesTruth
from core.workspace import EventLog, RunDir, Workspace, write_json_atomic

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
class SessionPlan:
    """What a run asks of its session. `rng_key`: what follows the seed and the stream in every
    random stream the session draws (a resumed board job's first board, so that it does not replay
    the boards before it)."""

    kind: str  # "run" or "job": how logs and messages name it
    cell: CellConfig
    cell_path: Path
    recipes: Mapping[Path, Recipe]  # in the order the tree places them
    workspace: Workspace
    new_run_dir: Callable[[], Path]  # called once the backend is built: a refused backend leaves no run behind
    seed: int
    learning: bool
    record_snapshots: bool
    world_changes: tuple[str, ...] = ()
    board_job: bool = False  # the components share one tree and the recipes are the whole board
    rng_key: tuple[int, ...] = ()
    training_queue: TrainingQueue | None = None  # shared by every component; None: each its own
    keep_contact: bool = True  # what the probes learn is written back to each component's contact.json


class RunSession:
    def __init__(self, plan: SessionPlan) -> None:
        self.plan, cell, seed = plan, plan.cell, plan.seed
        check_free_disk(plan.workspace.root, cell.records.min_free_mb, f"the {plan.kind} was not started")
        self.slots: dict[str, ComponentSlot] = {}
        for path, recipe in plan.recipes.items():
            cycle_plan = plan_for(recipe, cell)
            self.slots[recipe.name] = ComponentSlot.create(recipe, path, cycle_plan, servo_views(cell, recipe, cycle_plan),
                                                           scoped=plan.board_job)
            _load_contact(cycle_plan, plan.workspace.component(recipe.name).contact, cell.name)
        self._contact_at_start = {name: slot.plan.contact_knowledge.to_json(cell.name) for name, slot in self.slots.items()}
        backend = create_backend(cell, plan.cell_path, plan.recipes, np.random.default_rng([seed, 0, *plan.rng_key]),
                                 plan.world_changes, whole_board=plan.board_job)
        self.approach_rng = np.random.default_rng([seed, 1, *plan.rng_key])
        self.run_dir = RunDir(plan.new_run_dir())
        self.events = EventLog(self.run_dir.events)
        retention = enforce(self.run_dir.path.parent, policy_of(cell.records), running=self.run_dir.path)
        self._other_runs_bytes = self._others_of(retention.used_mb)
        self.records_stopped: str | None = None  # why this run writes no further snapshots or crops
        if retention.archived or retention.dropped or retention.over_budget:
            self.events.write("records_retained", archived=[run.name for run in retention.archived],
                              dropped=[run.name for run in retention.dropped], used_mb=round(retention.used_mb, 1),
                              over_budget=retention.over_budget)
        self.crop_log = CropLog(self.run_dir.path) if plan.record_snapshots else None
        self.tracker: Tracker | None = open_tracker(cell.tracking, cell.name) if plan.learning else None
        try:
            if plan.learning:
                for slot in self.slots.values():
                    component_key = (len(slot.name),) if plan.board_job else ()
                    slot.context = open_servo_context(slot.recipe, slot.views, plan.workspace, self.events,
                                                      np.random.default_rng([seed, 2, *plan.rng_key, *component_key]),
                                                      self.crop_log, cell.trainer, self.tracker, cell.learning.prior)
                    if plan.training_queue is not None:
                        slot.context.training_queue = plan.training_queue
            self.prior_training = PriorTraining(plan.workspace.root, self.contexts, self.events, self.tracker) if plan.learning and cell.learning.prior else None
        except BaseException:
            self.events.close()
            raise
        for slot in self.slots.values():
            slot.truth = backend.truth_recorder(slot.plan) if isinstance(backend, ProvidesTruth) else None
        self.worker = BackendWorker(backend)
        self.worker.start()
        self.snapshot_stream: IO[str] | None = self.run_dir.snapshots.open("w", encoding="utf-8") if plan.record_snapshots else None
        self.summary: dict[str, Any] = {}
        self.root: Behaviour | None = None
        self.tree: py_trees.trees.BehaviourTree | None = None
        self.recorder: SnapshotRecorder | None = None
        self.pacer = TrainingPacer()
        self.wall_start = time.monotonic()
        self._cycles_since_rotation = 0

    # -- what the session holds -------------------------------------------------------------
    @property
    def contexts(self) -> dict[str, ServoContext]:
        return {name: slot.context for name, slot in self.slots.items() if slot.context is not None}

    def summary_header(self) -> dict[str, Any]:
        """The summary's fields every run has, after the runner's own identity."""
        cell = self.plan.cell
        return {"cell": str(self.plan.cell_path), "backend": cell.backend_type, "profile": cell.profile,
                "tolerances": cell.tolerances, "seed": self.plan.seed}

    def now(self) -> float:
        return self.worker.call(lambda b: b.now())

    def elapsed_wall_s(self) -> float:
        return time.monotonic() - self.wall_start

    # -- start ------------------------------------------------------------------------------
    def connect(self, root: Behaviour, subtrees: Callable[[str], Iterable[Behaviour]], started: str, **fields: Any) -> None:
        """Connect the backend, set every component's subtrees up with its learning, start recording."""
        self.root = root
        self.tree = py_trees.trees.BehaviourTree(root)
        try:
            self.worker.call(lambda b: b.connect(), timeout_s=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise BackendError(
                f"{self.plan.cell_path}: backend '{self.plan.cell.backend_type}' did not connect within {CONNECT_TIMEOUT_S:.0f} s"
            ) from None
        for name, slot in self.slots.items():
            for subtree in subtrees(name):
                py_trees.trees.setup(subtree, timeout=CONNECT_TIMEOUT_S, worker=self.worker, servo=slot.context)
        contexts = self.contexts
        watch = (lambda: {name: context.status() for name, context in contexts.items()}) if contexts else None
        self.recorder = SnapshotRecorder(root, self.snapshot_stream, watch)
        self.events.write(started, run_dir=str(self.run_dir.path), **fields)
        self.wall_start = time.monotonic()

    # -- ticking ----------------------------------------------------------------------------
    def tick(self, index: int) -> dict[str, Any]:
        """One tick, and its snapshot (with the simulator's residual after a new servo iteration)."""
        assert self.tree is not None and self.recorder is not None, "connect() first"
        self.tree.tick()
        truths: dict[str, Any] = {}
        for name, slot in self.slots.items():
            truth = slot.new_servo_truth(self.worker)
            if truth is not None:
                truths = {**truth, "component": name} if self.plan.board_job else truth
        return self.recorder.record(self.tree.count, index, self.worker.backend.now(), self.elapsed_wall_s(),
                                    {"truth": truths} if truths else None)

    def idle(self) -> None:
        """Between ticks: wait for the backend's next activity, and keep the sim behind the wall
        clock while a training runs."""
        self.worker.wait_for_activity(IDLE_TICK_S)
        training = any(context.trainer.running for context in self.contexts.values()) or (
            self.prior_training is not None and self.prior_training.running)
        self.pacer.pace(training, self.worker.backend.now(), self.worker.pause)

    # -- records ----------------------------------------------------------------------------
    def write_summary(self) -> None:
        write_json_atomic(self.run_dir.summary, self.summary)

    def servo_summary(self, name: str) -> dict[str, Any]:
        context = self.slots[name].context
        assert context is not None
        return {"enabled": context.servoing, "model": context.state.model, "val_rmse_mm": context.state.val_rmse_mm,
                "dataset_insertions": len(context.dataset.insertion_ids())}

    def after_cycle(self, where: Mapping[str, Any], stopped_event: str, stopped_message: Callable[[str], str]) -> None:
        """After every cycle: a fault (below), then the disk: with less free than the cell's
        `records.min_free_mb`, the run stops here, everything finished recorded."""
        self.after_fault(where, stopped_event, stopped_message)
        try:
            check_free_disk(self.run_dir.path, self.plan.cell.records.min_free_mb, f"the {self.plan.kind} stopped")
        except DiskSpaceError as exc:
            self.summary["stopped"] = str(exc)
            self.write_summary()
            self.events.write(stopped_event, reason=str(exc), **where)
            raise DiskSpaceError(stopped_message(str(exc))) from None

    def cycle_recorded(self) -> None:
        """After each cycle of a run, each board of a job, its records complete: what the probes
        showed of each component's contact is kept for later runs, and every
        `records.rotate_every_cycles` of them, the snapshots so far are archived."""
        for name, slot in self.slots.items():
            contact = self.plan.workspace.component(name).contact
            if self.plan.keep_contact and contact.parent.is_dir():
                write_json_atomic(contact, slot.plan.contact_knowledge.to_json(self.plan.cell.name))
        if self.prior_training is not None:
            self.prior_training.between_cycles()
        self._cycles_since_rotation += 1
        every = self.plan.cell.records.rotate_every_cycles
        if every is not None and self._cycles_since_rotation >= every:
            self.rotate_snapshots()
        self._keep_records_within_budget()

    def _others_of(self, runs_used_mb: float) -> float:
        """Of what `enforce()` found the runs take, the bytes that are not this run's."""
        return runs_used_mb * MB - directory_bytes(self.run_dir.path)

    def records_used_mb(self) -> float:
        """What this component's (a job's: this job's) runs take on disk, this one included."""
        return (self._other_runs_bytes + directory_bytes(self.run_dir.path)) / MB

    def _keep_records_within_budget(self) -> None:
        """Over `records.budget_mb` as it runs: this run's records are archived at once, then the
        older runs' records dropped, oldest first; still over (this run's kept records alone), it
        writes no further snapshots or crops: the cycles, their summaries and events and the datasets
        go on whole."""
        records = self.plan.cell.records
        if records.budget_mb is None or self.records_stopped is not None or self.records_used_mb() <= records.budget_mb:
            return
        self.rotate_snapshots()
        retention = enforce(self.run_dir.path.parent, policy_of(records), running=self.run_dir.path)
        self._other_runs_bytes = self._others_of(retention.used_mb)
        used = retention.used_mb
        self.events.write("records_over_budget", used_mb=round(used, 3), budget_mb=records.budget_mb,
                          dropped=[run.name for run in retention.dropped])
        if used <= records.budget_mb:
            return
        self.records_stopped = (
            f"{self.run_dir.path.parent}: the runs' records take {used:.4g} MB, over records.budget_mb ({records.budget_mb:.4g} MB) "
            "with the older runs' snapshots, crops and frames dropped: this run writes no further snapshots or crops "
            "(cycles, summaries, event logs and datasets go on); raise records.budget_mb or lower "
            "records.rotate_every_cycles in the cell config")
        logger.warning("%s", self.records_stopped)
        self.events.write("records_stopped", reason=self.records_stopped)
        self.summary["records_stopped"] = self.records_stopped
        self.write_summary()
        if self.recorder is not None:
            self.recorder.stop_writing()
        if self.crop_log is not None:
            self.crop_log.stop()

    def restart_contact_knowledge(self, slot: ComponentSlot) -> None:
        """The component's contact knowledge as the run began (replayed trials: each starts alike)."""
        knowledge = slot.plan.contact_knowledge
        knowledge.new_part()
        knowledge.load(self._contact_at_start[slot.name], self.plan.cell.name)

    def rotate_snapshots(self) -> None:
        """Archive the cycles recorded so far as an older run's are (`core.retention`) and go on
        writing snapshots into a new file."""
        self._cycles_since_rotation = 0
        if self.snapshot_stream is None or self.recorder is None or self.records_stopped is not None:
            return
        self.snapshot_stream.close()
        closed = self.run_dir.snapshots.with_name(self.run_dir.snapshots.name + ".closed")
        self.run_dir.snapshots.replace(closed)
        self.snapshot_stream = self.run_dir.snapshots.open("w", encoding="utf-8")
        self.recorder.rotate(self.snapshot_stream)
        freed = archive_running(self.run_dir.path, closed, self.plan.cell.records.sample_every_cycles)
        self.events.write("records_rotated", freed_mb=round(freed / 2**20, 2))

    def after_fault(self, where: Mapping[str, Any], stopped_event: str, stopped_message: Callable[[str], str]) -> None:
        """After a cycle: a recovered fault is recorded and the run goes on; one the cell cannot
        recover from is recorded and stops the run with `stopped_message(fault message)`."""
        fault = recover_after_fault(self.worker)
        if fault is None:
            return
        if fault.actions is not None:
            self.events.write("recovered", fault=fault.fault, actions=fault.actions, **where)
            self.summary.setdefault("recoveries", []).append({"fault": fault.fault, "actions": fault.actions, **where})
            self.write_summary()
            return
        self.summary["fault"] = fault.fault
        self.write_summary()
        self.events.write(stopped_event, reason=fault.fault, **where)
        raise BackendError(stopped_message(fault.message))

    def mark_interrupted(self, event: str, **fields: Any) -> None:
        self.summary["interrupted"] = True
        self.write_summary()
        self.events.write(event, **fields)

    # -- the end ----------------------------------------------------------------------------
    def close(self) -> None:
        """However the run ends (done, fault, Ctrl-C, an error): the arm stops first, every running
        leaf is terminated (py_trees' shutdown() alone would not), trainings stop, and nothing below
        can hang."""
        self.worker.backend.stop()  # thread-safe: the move in progress stops at its next poll
        if self.root is not None and self.tree is not None:
            self.root.stop(Status.INVALID)
            self.tree.shutdown()
        for name, context in self.contexts.items():
            if context.trainer.running:
                logger.warning("%s: the %s ended during training; training restarts on the next run", name, self.plan.kind)
                context.event("training_stopped", reason=f"{self.plan.kind} ended")
                context.trainer.stop()
        if self.prior_training is not None:
            self.prior_training.stop()
        finish_tracking(self.tracker, self.contexts.values())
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


def _load_contact(plan: CyclePlan, path: Path, cell: str) -> None:
    """A component's contact as earlier runs in this cell measured it (`core.probing`); a file that
    cannot be read is set aside with a warning: the probes measure it again."""
    if not path.is_file():
        return
    try:
        loaded = plan.contact_knowledge.load(json.loads(path.read_text(encoding="utf-8")), cell)
    except (ValueError, TypeError, AttributeError) as exc:
        logger.warning("%s: not read (%s); the probes will measure the contact again", path, exc)
        return
    if not loaded:
        logger.info("%s: measured in another cell; the probes will measure this one's", path)
