"""Runs cell cycles: builds the tree, ticks it without blocking, records summaries and snapshots."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.snapshots import SNAPSHOT_FILE, SnapshotRecorder, render_snapshot
from behaviors.tree import build_cycle_tree
from cell.backend import SimulationTruth
from cell.backend_worker import BackendWorker
from cell.backends import backend_settings, create_backend
from cell.cameras import window_around
from cell.cell_config import CellConfig
from cell.errors import BackendError
from cell.geometry import MM, Pose, project_inplane, sample_disc
from cell.plan import plan_for
from cell.recipe import Recipe, check_board_layout, load_recipe
from cell.workspace import EventLog, Workspace, write_json_atomic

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


class CycleRunner:
    """Owns backend, worker, tree and recorders for one `cell run`."""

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

    def run(self) -> RunResult:
        settings = backend_settings(self.cell, self.cell_path)
        recipes = board_recipes(settings, self.recipe, self.recipe_path)
        seed = self.options.seed
        backend = create_backend(self.cell, settings, recipes, np.random.default_rng([seed, 0]))
        approach_rng = np.random.default_rng([seed, 1])
        run_dir = self.workspace.new_run_dir(self.recipe.name, seed)
        result = RunResult(run_dir)
        events = EventLog(run_dir / "events.jsonl")
        snapshot_stream = (run_dir / SNAPSHOT_FILE).open("w", encoding="utf-8") if self.options.record_snapshots else None
        worker = BackendWorker(backend)
        worker.start()
        cycle_index = [0]
        windows = {cam.name: window_around(cam, self.plan.contact.position + self.plan.direction * self.recipe.pin_length_mm * MM) for cam in self.cell.cameras}
        root = build_cycle_tree(
            self.recipe,
            self.plan,
            self.cell.safe_height_mm * MM,
            frame_windows=windows if self.options.record_frames else None,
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
            "complete": False,
            "records": result.records,
        }
        try:
            try:
                worker.call(lambda b: b.connect(), timeout_s=CONNECT_TIMEOUT_S)
            except TimeoutError:
                raise BackendError(f"{self.cell_path}: backend '{self.cell.backend_type}' did not connect within {CONNECT_TIMEOUT_S:.0f} s") from None
            tree.setup(timeout=CONNECT_TIMEOUT_S, worker=worker)
            client = py_trees.blackboard.Client(name="CycleRunner")
            for key in keys.CYCLE_KEYS_WITH_DEFAULTS:
                client.register_key(key, access=Access.WRITE)
            servo_key = keys.servo_enabled_key(self.recipe.name)
            client.register_key(servo_key, access=Access.WRITE)
            client.set(servo_key, False)
            recorder = SnapshotRecorder(root, snapshot_stream)
            events.write("run_started", component=self.recipe.name, seed=seed, run_dir=str(run_dir))
            wall_start = time.monotonic()
            for index in range(self.options.insertions):
                cycle_index[0] = index
                for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
                    client.set(key, default)
                offset = sample_disc(approach_rng, self.options.initial_error_mm * MM)
                client.set(keys.APPROACH_OFFSET, offset)
                cycle_started = worker.call(lambda b: b.now())
                while True:
                    tree.tick()
                    snapshot = recorder.record(tree.count, index, worker.backend.now(), time.monotonic() - wall_start)
                    if root.status != Status.RUNNING:
                        break
                    worker.wait_for_activity(IDLE_TICK_S)
                record = self._record(index, client, worker, cycle_started, offset, root.status)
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
            summary["complete"] = True
            summary["aggregate"] = aggregate(result.records)
            summary["wall_time_s"] = round(time.monotonic() - wall_start, 3)
            write_json_atomic(run_dir / "summary.json", summary)
            events.write("run_finished", **summary["aggregate"])
        except KeyboardInterrupt:
            summary["interrupted"] = True
            write_json_atomic(run_dir / "summary.json", summary)
            events.write("run_interrupted", cycles_recorded=len(result.records))
            raise RunInterrupted(run_dir, len(result.records)) from None
        finally:
            tree.shutdown()
            try:
                worker.call(lambda b: b.disconnect(), timeout_s=30.0)
            finally:
                worker.shutdown()
                events.close()
                if snapshot_stream is not None:
                    snapshot_stream.close()
        return result

    def _record(
        self, index: int, client: Any, worker: BackendWorker, cycle_started: float, offset: np.ndarray, status: Status
    ) -> dict[str, Any]:
        start: Pose | None = client.get(keys.SEARCH_START)
        inserted_at = client.get(keys.INSERTED_AT)
        started_s, inserted_s = client.get(keys.INSERTION_STARTED_S), client.get(keys.INSERTED_S)
        success = status == Status.SUCCESS and inserted_at is not None
        attempts = int(client.get(keys.ATTEMPTS) or 0)
        retrospective = None
        if success and start is not None:
            retrospective = float(np.linalg.norm(project_inplane(inserted_at - start.position, self.plan.direction))) / MM
        true_error = None
        backend = worker.backend
        if start is not None and isinstance(backend, SimulationTruth):
            centered = worker.call(lambda b: b.true_centered_tcp())  # type: ignore[attr-defined]
            if centered is not None:
                true_error = float(np.linalg.norm(project_inplane(start.position - centered, self.plan.direction))) / MM
        now = worker.call(lambda b: b.now())
        return {
            "index": index,
            "success": success,
            "outcome": "inserted" if success else ("grasp_failed" if start is None else "rejected"),
            "failure_reason": None if success else client.get(keys.FAILURE_REASON),
            "time_s": round(inserted_s - started_s, 4) if success else None,
            "attempts": attempts,
            "servo_used": False,
            "center_hit": success and attempts == 1,
            "retrospective_error_mm": None if retrospective is None else round(retrospective, 5),
            "true_initial_error_mm": None if true_error is None else round(true_error, 5),
            "approach_offset_mm": [round(float(v) / MM, 5) for v in offset],
            "grasp_attempts": int(client.get(keys.GRASP_ATTEMPTS) or 0),
            "cycle_time_s": round(now - cycle_started, 4),
            "frames": client.get(keys.FRAMES_SAVED),
        }
