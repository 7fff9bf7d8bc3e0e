"""`cell evaluate --executor ray`: each mode's remaining trials as one Ray task, on a simulated cell
of its own on whichever worker runs it.

A task gets everything as values (the recipe and cell as loaded, the board's recipe files, the
servo state and model in use as bytes) and hands back its records and its run directory, which
land in OUT and the workspace as a local run's would: every trial's world and approach come from
the seed and its index alone, so the records are those a local run makes (host-measured figures,
such as inference time, aside; and with `time_model.charge_compute_time`, the cell clock they feed)."""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cell.evaluation.trials import TrialWork
from cell.fleet.ray_cluster import EVALUATION_CODE, ClusterUnavailable, connect, watch_cluster
from cell.running.backends import backend_settings
from core.cell_config import CellConfig, TrainingExecution
from core.packing import pack_directory, pack_files, unpack_directory
from core.servo_state import STATE_FILE, ServoState
from core.workspace import CONTACT_FILE, RUNS_DIR, Workspace

logger = logging.getLogger(__name__)

POLL_S = 2.0


def _board_files(cell: CellConfig, cell_path: Path) -> list[tuple[str, str]]:
    settings = backend_settings(cell, cell_path)
    loaded = getattr(settings, "loaded_board_recipes", None)
    return [(path.name, path.read_text(encoding="utf-8")) for path in (loaded() if loaded else {})]


def _component_files(workspace: Workspace, work: TrialWork) -> bytes:
    """What the component's probes learnt of the contact (every mode probes), and servo.json and
    the model directory in use for a mode that servoes."""
    component_dir = workspace.component_dir(work.recipe.name)
    files = [Path(CONTACT_FILE)] if (component_dir / CONTACT_FILE).is_file() else []
    if work.options.learning:
        state = ServoState.load(component_dir, work.recipe.collection.insertions)
        files.append(Path(STATE_FILE))
        if state.model is not None:
            model_dir = Path(state.model).parent
            files += [model_dir / f.name for f in sorted((component_dir / model_dir).iterdir()) if f.is_file()]
    return pack_files(component_dir, files)


def run_trials(job: dict[str, Any], component: bytes | None) -> dict[str, Any]:
    """A Ray task's body: one mode's trials on a fresh simulated cell in a scratch directory
    (`component`: the packed contact, and the servo state and model for a mode that servoes)."""
    import torch

    from cell.running.runner import CycleRunner

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="servocell-trials-") as scratch:
        root = Path(scratch)
        board = []
        for index, (name, text) in enumerate(job["board_recipes"]):
            path = root / "board" / f"{index}-{name}"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
            board.append(str(path))
        cell: CellConfig = job["cell"]
        backend = {**cell.backend, **({"board_recipes": board} if "board_recipes" in cell.backend else {})}
        cell = cell.model_copy(update={"backend": backend, "trainer": TrainingExecution(), "tracking": None})
        workspace = Workspace(root / "workspace")
        component_dir = workspace.component_dir(job["recipe"].name)
        if component is not None:
            unpack_directory(component, component_dir)
        records: list[dict[str, Any]] = []
        result = CycleRunner(job["recipe"], Path(job["recipe_path"]), cell, Path(job["cell_path"]), workspace,
                             job["options"], lambda record, _snapshot: records.append(record)).run()
        return {"records": records, "run": pack_directory(result.run_dir), "run_name": result.run_dir.name}


class RayTrialExecutor:
    """A `cell.evaluation.trials.TrialExecutor` on the Ray cluster at `address`."""

    def __init__(self, address: str, connect_timeout_s: float = 30.0) -> None:
        self.address, self.connect_timeout_s = address, connect_timeout_s

    def run(self, work: list[TrialWork], cell_path: Path, workspace: Workspace,
            finished: Callable[[TrialWork, list[dict[str, Any]]], None]) -> None:
        if not work:
            return
        ray = connect(self.address, self.connect_timeout_s, EVALUATION_CODE)
        lost: list[str] = []
        stop_watching = watch_cluster(self.address, lost.append)
        try:
            self._run(ray, work, cell_path, workspace, finished, lost)
        finally:
            stop_watching.set()
            threading.Thread(target=ray.shutdown, daemon=True).start()  # a dead cluster would hold it up

    def _run(self, ray: Any, work: list[TrialWork], cell_path: Path, workspace: Workspace,
             finished: Callable[[TrialWork, list[dict[str, Any]]], None], lost: list[str]) -> None:
        task = ray.remote(run_trials).options(num_cpus=1)
        board = _board_files(work[0].cell, cell_path)
        pending = {}
        models: dict[str, Any] = {}  # each component's contact, servo state and model, in the object store once
        for item in work:
            job = {"recipe": item.recipe, "recipe_path": str(item.component.path), "cell": item.cell, "cell_path": str(cell_path),
                   "options": item.options, "board_recipes": board}
            key = f"{item.recipe.name}:{item.options.learning}"
            if key not in models:
                models[key] = ray.put(_component_files(workspace, item))
            pending[task.remote(job, models[key])] = item
        logger.info("%d modes' trials submitted to the Ray cluster at %s", len(pending), self.address)
        started = time.monotonic()
        while pending:
            if lost:
                raise ClusterUnavailable(f"{lost[0]}; the trials finished so far are saved: run the same command again to continue")
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            for ref in ready:
                item = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise (exc.cause if exc.cause is not None else exc) from None
                except ray.exceptions.RayError as exc:
                    raise ClusterUnavailable(f"Ray cluster at {self.address} lost {item.recipe.name} {item.mode} "
                                             f"({type(exc).__name__}: {exc}); run the same command again to continue") from None
                _land_run(workspace, item.recipe.name, result["run_name"], result["run"])
                finished(item, result["records"])
                logger.info("%s %s: %d trials back after %.0f s", item.recipe.name, item.mode, len(result["records"]),
                            time.monotonic() - started)


def _land_run(workspace: Workspace, component: str, name: str, packed: bytes) -> Path:
    """A run directory from a worker into the component's runs (beside, not over, one of the same name)."""
    runs = workspace.component_dir(component) / RUNS_DIR
    target, suffix = runs / name, 1
    while target.exists():
        target, suffix = runs / f"{name}-{suffix}", suffix + 1
    unpack_directory(packed, target)
    return target
