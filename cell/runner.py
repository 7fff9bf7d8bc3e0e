"""Runs cell cycles: builds the tree, ticks it without blocking, records summaries and snapshots."""

from __future__ import annotations

import logging
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.context import ServoContext
from behaviors.snapshots import SNAPSHOT_FILE, SnapshotRecorder, render_snapshot
from behaviors.tree import build_cycle_tree
from cell.backend import FaultReporting, ReplayableWorld, SimulationTruth
from cell.backend_worker import BackendWorker
from cell.backends import backend_settings, create_backend
from cell.cell_config import CellConfig
from cell.crops import servo_views
from cell.dataset import Dataset, DatasetError
from cell.errors import BackendError, CellError, ConfigError
from cell.geometry import MM, Pose, project_inplane, sample_disc
from cell.plan import plan_for
from cell.recipe import Recipe, check_board_layout, load_recipe
from cell.servo_state import ServoState
from cell.training import TrainingSupervisor
from cell.workspace import EventLog, Workspace, write_json_atomic
from models.inference import ServoModel
from models.regressor import ModelError

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 120.0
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
    shifts: tuple[str, ...] = ()  # simulator only: world changes as KIND@N (sim.config.parse_shift)


@dataclass
class RunResult:
    run_dir: Path
    records: list[dict[str, Any]] = field(default_factory=list)
    failed_snapshots: list[str] = field(default_factory=list)


def board_recipes(settings: Any, recipe: Recipe, recipe_path: Path) -> list[Recipe]:
    """The run's recipe plus every other footprint the (simulated) board carries, checked for
    pads on top of each other."""
    others = {Path(path): load_recipe(Path(path)) for path in getattr(settings, "board_recipes", [])}
    others = {path: other for path, other in others.items() if other.name != recipe.name}
    check_board_layout({**others, recipe_path: recipe})  # the run's recipe last: it is the one blamed
    return [recipe, *others.values()]


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def aggregate(records: list[dict[str, Any]]) -> dict[str, Any]:
    result = _aggregate(records)
    servoed = [r for r in records if r.get("servo_used")]
    if servoed:
        result["with_servo"] = {
            **_aggregate(servoed),
            "mean_residual_after_servo_mm": _mean(
                [r["residual_after_servo_mm"] for r in servoed if r["residual_after_servo_mm"] is not None]
            ),
            "refused": sum(1 for r in servoed if r.get("servo_refused")),
        }
        result["without_servo"] = _aggregate([r for r in records if not r.get("servo_used")])
    return result


def _aggregate(records: list[dict[str, Any]]) -> dict[str, Any]:
    successes = [r for r in records if r["success"]]
    return {
        "insertions": len(records),
        "successes": len(successes),
        "failures": len(records) - len(successes),
        "center_hits": sum(1 for r in records if r["center_hit"]),
        "mean_time_s": _mean([r["time_s"] for r in successes]),
        "median_time_s": float(np.median([r["time_s"] for r in successes])) if successes else None,
        "max_time_s": max((r["time_s"] for r in successes), default=None),
        "mean_attempts": _mean([float(r["attempts"]) for r in successes]),
        "mean_retrospective_error_mm": _mean([r["retrospective_error_mm"] for r in successes]),
        "mean_true_initial_error_mm": _mean(
            [r["true_initial_error_mm"] for r in records if r["true_initial_error_mm"] is not None]
        ),
    }


def _inplane_mm(vector: np.ndarray, direction: np.ndarray) -> float:
    return float(np.linalg.norm(project_inplane(vector, direction))) / MM


class CycleRunner:
    """Owns backend, worker, tree, training supervisor and recorders for one `cell run`."""

    def __init__(
        self,
        recipe: Recipe,
        recipe_path: Path,
        cell: CellConfig,
        cell_path: Path,
        workspace: Workspace,
        options: RunOptions,
        on_cycle: Callable[[dict[str, Any], str | None], None] | None = None,
    ) -> None:
        self.recipe = recipe
        self.recipe_path = recipe_path
        self.cell = cell
        self.cell_path = cell_path
        self.workspace = workspace
        self.options = options
        self.on_cycle = on_cycle
        self.plan = plan_for(recipe, cell)
        self.views = servo_views(cell, recipe, self.plan)

    def _servo_context(self, events: EventLog, seed: int) -> ServoContext:
        recipe, component_dir = self.recipe, self.workspace.component_dir(self.recipe.name)
        try:
            state = ServoState.load(component_dir, recipe.collection.insertions)
        except ValueError as exc:
            raise CellError(str(exc)) from None
        context = ServoContext(
            recipe=recipe, cameras=self.views.cameras, crops=self.views.crops, windows=self.views.windows,
            component_dir=component_dir, dataset=Dataset(component_dir / "dataset").open(), state=state,
            supervisor=TrainingSupervisor(component_dir), sample_rng=np.random.default_rng([seed, 2]), events=events,
        )
        try:
            context.dataset.samples(context.crop_parameters)
        except DatasetError as exc:
            logger.error("%s: %s; collection and training are off, the cell keeps inserting with spiral search", recipe.name, exc)
            context.collection_enabled = False
            context.notes.append(str(exc))
        if state.enabled and state.model is not None:
            try:
                context.model = ServoModel.load(component_dir / state.model, context.crop_parameters, recipe.appearance_hash())
                events.write("model_loaded", model=state.model, val_rmse_mm=state.val_rmse_mm)
            except ModelError as exc:
                logger.error("%s: %s; servoing stays off until a new model passes the gate", recipe.name, exc)
                context.notes.append(str(exc))
                state.enabled = False
                state.trained_on_insertions = 0
        elif state.enabled:
            state.enabled = False
        return context

    def _with_shifts(self, settings: Any) -> Any:
        if not self.options.shifts:
            return settings
        if not hasattr(settings, "shifts"):
            raise ConfigError(self.cell_path, "backend.type", f"--shift needs a simulated cell, not '{self.cell.backend_type}'")
        from sim.config import parse_shift

        try:
            extra = [parse_shift(text) for text in self.options.shifts]
        except ValueError as exc:
            raise CellError(str(exc)) from None
        return settings.model_copy(update={"shifts": [*settings.shifts, *extra]})

    def run(self) -> RunResult:
        settings = self._with_shifts(backend_settings(self.cell, self.cell_path))
        recipes = board_recipes(settings, self.recipe, self.recipe_path)
        seed = self.options.seed
        backend = create_backend(self.cell, settings, recipes, np.random.default_rng([seed, 0]))
        approach_rng = np.random.default_rng([seed, 1])
        run_dir = self.workspace.new_run_dir(self.recipe.name, seed)
        result = RunResult(run_dir)
        events = EventLog(run_dir / "events.jsonl")
        context = self._servo_context(events, seed) if self.options.learning else None
        snapshot_stream = (run_dir / SNAPSHOT_FILE).open("w", encoding="utf-8") if self.options.record_snapshots else None
        worker = BackendWorker(backend)
        worker.start()
        cycle_index = [0]
        root = build_cycle_tree(
            self.recipe,
            self.plan,
            self.cell.safe_height_mm * MM,
            learning=self.options.learning,
            collect=self.options.collect,
            frame_windows=self.views.windows if self.options.record_frames else None,
            frames_directory=lambda: run_dir / "frames" / f"{cycle_index[0]:04d}",
        )
        tree = py_trees.trees.BehaviourTree(root)
        summary: dict[str, Any] = {
            "component": self.recipe.name,
            "recipe": str(self.recipe_path),
            "cell": str(self.cell_path),
            "backend": self.cell.backend_type,
            "seed": seed,
            "insertions_requested": self.options.insertions,
            "initial_error_mm": self.options.initial_error_mm,
            "insertion_tolerance_mm": self.recipe.insertion_tolerance_mm,
            "spiral_tolerance_mm": self.recipe.spiral.tolerance_mm,
            "learning": self.options.learning,
            "notes": list(context.notes) if context else [],
            "complete": False,
            "records": result.records,
        }
        try:
            try:
                worker.call(lambda b: b.connect(), timeout_s=CONNECT_TIMEOUT_S)
            except TimeoutError:
                raise BackendError(f"{self.cell_path}: backend '{self.cell.backend_type}' did not connect within {CONNECT_TIMEOUT_S:.0f} s") from None
            tree.setup(timeout=CONNECT_TIMEOUT_S, worker=worker, servo=context)
            client = self._blackboard(context)
            recorder = SnapshotRecorder(root, snapshot_stream)
            events.write("run_started", component=self.recipe.name, seed=seed, run_dir=str(run_dir),
                         servo_enabled=bool(context and context.state.enabled))
            wall_start = time.monotonic()
            pacer = _TrainingPacer()
            first = self.options.first_cycle
            for index in range(first, first + self.options.insertions):
                cycle_index[0] = index
                for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
                    client.set(key, default)
                if self.options.replay_seeded_cycles:
                    component_key = zlib.crc32(self.recipe.name.encode())  # components do not share trials
                    approach_rng = np.random.default_rng([seed, 1, index, component_key])
                    self._restart_world(worker, np.random.default_rng([seed, 0, index, component_key]))
                offset = sample_disc(approach_rng, self.options.initial_error_mm * MM)
                client.set(keys.APPROACH_OFFSET, offset)
                cycle_started = worker.call(lambda b: b.now())
                truth_iterations = 0
                while True:
                    tree.tick()
                    extra = None
                    iterations = client.get(keys.SERVO_ITERATIONS) or []
                    if len(iterations) != truth_iterations:
                        truth_iterations = len(iterations)
                        extra = self._servo_truth(worker, iterations)
                    snapshot = recorder.record(tree.count, index, worker.backend.now(), time.monotonic() - wall_start, extra)
                    if root.status != Status.RUNNING:
                        break
                    worker.wait_for_activity(IDLE_TICK_S)
                    if context is not None:
                        pacer.pace(context.supervisor.running, worker.backend.now())
                record = self._record(index, client, worker, cycle_started, offset, root.status)
                if context is not None and record["collected_insertion"] is not None:
                    self._write_truth(worker, context, int(record["collected_insertion"]))
                result.records.append(record)
                events.write("cycle_finished", **{k: v for k, v in record.items()})
                failed_snapshot = None
                if root.status == Status.FAILURE:
                    failed_snapshot = render_snapshot(snapshot)
                    result.failed_snapshots.append(failed_snapshot)
                    logger.warning("cycle %d failed: %s", index, record["failure_reason"])
                summary["aggregate"] = aggregate(result.records)
                write_json_atomic(run_dir / "summary.json", summary)
                if self.on_cycle is not None:
                    self.on_cycle(record, failed_snapshot)
                fault = worker.backend.fault() if isinstance(worker.backend, FaultReporting) else None
                if fault is not None:
                    summary["fault"] = fault
                    write_json_atomic(run_dir / "summary.json", summary)
                    events.write("run_stopped", reason=fault, cycles_recorded=len(result.records))
                    raise BackendError(f"{fault}; the run stopped after {len(result.records)} cycles, all recorded in {run_dir}")
                if self.options.until_servo_enabled and context is not None and context.state.enabled and context.model:
                    events.write("servo_enabled_stop", cycles=len(result.records))
                    break
            summary["complete"] = True
            summary["aggregate"] = aggregate(result.records)
            summary["wall_time_s"] = round(time.monotonic() - wall_start, 3)
            if context is not None:
                summary["servo"] = {"enabled": context.state.enabled, "model": context.state.model,
                                    "val_rmse_mm": context.state.val_rmse_mm,
                                    "dataset_insertions": len(context.dataset.insertion_ids())}
            write_json_atomic(run_dir / "summary.json", summary)
            events.write("run_finished", **summary["aggregate"])
        except KeyboardInterrupt:
            summary["interrupted"] = True
            write_json_atomic(run_dir / "summary.json", summary)
            events.write("run_interrupted", cycles_recorded=len(result.records))
            raise RunInterrupted(run_dir, len(result.records)) from None
        finally:
            tree.shutdown()
            if context is not None and context.supervisor.running:
                logger.warning("%s: the run ended during training; training restarts on the next run", self.recipe.name)
                events.write("training_stopped", reason="run ended")
                context.supervisor.stop()
            try:
                worker.call(lambda b: b.disconnect(), timeout_s=30.0)
            finally:
                worker.shutdown()
                events.close()
                if snapshot_stream is not None:
                    snapshot_stream.close()
        return result

    def _blackboard(self, context: ServoContext | None) -> Any:
        client = py_trees.blackboard.Client(name="CycleRunner")
        for key in keys.CYCLE_KEYS_WITH_DEFAULTS:
            client.register_key(key, access=Access.WRITE)
        name = self.recipe.name
        for key in (keys.servo_enabled_key(name), keys.data_count_key(name), keys.data_required_key(name)):
            client.register_key(key, access=Access.WRITE)
        client.set(keys.servo_enabled_key(name), bool(context and context.state.enabled and context.model))
        if context is not None:
            count = len(context.dataset.insertion_ids()) if context.collection_enabled else 0
            required = context.state.required_insertions if context.collection_enabled else 0
            client.set(keys.data_count_key(name), count)
            client.set(keys.data_required_key(name), required)
        else:
            client.set(keys.data_count_key(name), 0)
            client.set(keys.data_required_key(name), 0)
        return client

    def _restart_world(self, worker: BackendWorker, rng: np.random.Generator) -> None:
        if not isinstance(worker.backend, ReplayableWorld):
            raise BackendError(
                f"{self.cell_path}: backend '{self.cell.backend_type}' cannot replay a seeded world; "
                "paired trials need the simulator"
            )
        worker.call(lambda b: b.restart_world(rng))  # type: ignore[attr-defined]

    def _true_centre(self, worker: BackendWorker) -> np.ndarray | None:
        if not isinstance(worker.backend, SimulationTruth):
            return None
        return worker.call(lambda b: b.true_centered_tcp())  # type: ignore[attr-defined,no-any-return]

    def _servo_truth(self, worker: BackendWorker, iterations: list[dict[str, Any]]) -> dict[str, Any] | None:
        centre = self._true_centre(worker)
        last = iterations[-1] if iterations else None
        if centre is None or last is None or "tcp_after_mm" not in last:
            return None
        after = np.asarray(last["tcp_after_mm"]) * MM
        return {"truth": {"servo_iteration": last["iteration"], "residual_mm": round(_inplane_mm(after - centre, self.plan.direction), 5)}}

    def _write_truth(self, worker: BackendWorker, context: ServoContext, insertion: int) -> None:
        """For evaluation only (the sim's truth beside the labels; training never reads it)."""
        centre = self._true_centre(worker)
        if centre is None:
            return
        labels = context.dataset.labels(insertion)
        origin = np.asarray(labels["label_origin_mm"]) * MM
        entries = []
        for entry in labels["samples"]:
            geometry = context.crops[entry["camera"]]
            position = origin + np.asarray(entry["offset_mm"]) * MM
            q_true = float((centre - position) @ geometry.error_direction)
            entries.append({"sample": entry["sample"], "camera": entry["camera"], "q_true_mm": q_true / MM,
                            "y_true": q_true * geometry.focal_px / (geometry.size_px * geometry.depth_m)})
        truth = {"true_centre_mm": [float(v) / MM for v in centre],
                 "label_origin_error_mm": _inplane_mm(origin - centre, self.plan.direction), "samples": entries}
        write_json_atomic(context.dataset.insertions_dir / f"{insertion:06d}" / "truth.json", truth)

    def _record(
        self, index: int, client: Any, worker: BackendWorker, cycle_started: float, offset: np.ndarray, status: Status
    ) -> dict[str, Any]:
        approach: Pose | None = client.get(keys.APPROACH_START)
        search_start: Pose | None = client.get(keys.SEARCH_START)
        inserted_at = client.get(keys.INSERTED_AT)
        started_s, inserted_s = client.get(keys.INSERTION_STARTED_S), client.get(keys.INSERTED_S)
        success = status == Status.SUCCESS and inserted_at is not None
        attempts = int(client.get(keys.ATTEMPTS) or 0)
        iterations = client.get(keys.SERVO_ITERATIONS) or []
        direction = self.plan.direction
        retrospective = None
        if success and approach is not None:
            retrospective = _inplane_mm(inserted_at - approach.position, direction)
        true_error = residual = None
        centre = self._true_centre(worker) if approach is not None else None
        if centre is not None and approach is not None:
            true_error = _inplane_mm(approach.position - centre, direction)
            if iterations and search_start is not None:
                residual = _inplane_mm(search_start.position - centre, direction)
        now = worker.call(lambda b: b.now())
        return {
            "index": index,
            "success": success,
            "outcome": "inserted" if success else ("grasp_failed" if approach is None else "rejected"),
            "failure_reason": None if success else client.get(keys.FAILURE_REASON),
            "time_s": round(inserted_s - started_s, 4) if success else None,
            "attempts": attempts,
            "servo_used": bool(iterations),
            "servo_refused": bool(client.get(keys.SERVO_REFUSED)),
            "servo_iterations": iterations,
            "residual_after_servo_mm": None if residual is None else round(residual, 5),
            "center_hit": success and attempts == 1,
            "retrospective_error_mm": None if retrospective is None else round(retrospective, 5),
            "true_initial_error_mm": None if true_error is None else round(true_error, 5),
            "approach_offset_mm": [round(float(v) / MM, 5) for v in offset],
            "grasp_attempts": int(client.get(keys.GRASP_ATTEMPTS) or 0),
            "collected_insertion": client.get(keys.COLLECTED),
            "cycle_time_s": round(now - cycle_started, 4),
            "time_split_s": _time_split(success, started_s, client.get(keys.SEARCH_STARTED_S), inserted_s, iterations),
            "frames": client.get(keys.FRAMES_SAVED),
            "monitor": client.get(keys.MONITOR_VERDICT),
        }


def _time_split(
    success: bool, started_s: float | None, search_started_s: float | None, inserted_s: float | None,
    iterations: list[dict[str, Any]],
) -> dict[str, float] | None:
    """Where an insertion's time went, on the cell clock: servo capture, inference and motion,
    then spiral search (its moves and probes); `other` is the rest (gates, ticks)."""
    if not success or started_s is None or search_started_s is None or inserted_s is None:
        return None
    split = {
        "capture": sum(float(i.get("capture_s", 0.0)) for i in iterations),
        "inference": sum(float(i.get("inference_s", 0.0)) for i in iterations),
        "motion": sum(float(i.get("move_s", 0.0)) for i in iterations),
        "spiral_search": inserted_s - search_started_s,
    }
    split["other"] = (inserted_s - started_s) - sum(split.values())
    return {name: round(value, 4) for name, value in split.items()}


class _TrainingPacer:
    """While training runs, the simulated cell may not run ahead of the wall clock: on a real cell
    the spiral-only cycles and the training share one time base."""

    def __init__(self) -> None:
        self._anchor: tuple[float, float] | None = None

    def pace(self, training: bool, sim_now: float) -> None:
        if not training:
            self._anchor = None
            return
        if self._anchor is None:
            self._anchor = (sim_now, time.monotonic())
            return
        sim_elapsed = sim_now - self._anchor[0]
        wall_elapsed = time.monotonic() - self._anchor[1]
        if sim_elapsed > wall_elapsed:
            time.sleep(min(sim_elapsed - wall_elapsed, 0.25))
