"""Crash consistency, proven by killing: `cell run` is SIGKILLed at chosen moments (during a spiral,
a collection, a dataset commit, a training, a servo.json update, a summary rewrite, or at random),
and after each kill and restart the workspace must still hold what a crash may never break."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.config_loading import deep_merge
from core.dataset import Dataset, DatasetError
from core.workspace import DATASET_DIR, EVENTS_FILE, MODELS_DIR, RUNS_DIR, SERVO_STATE_FILE, SUMMARY_FILE, WRITER_LOCK

logger = logging.getLogger(__name__)

PHASES = ("spiral", "collection", "commit", "training", "servo_update", "summary_rewrite", "random")
# Every phase within seconds: few, small samples, a tiny training.
QUICK_LEARNING: dict[str, Any] = {
    "servo": {"crop_size_px": 32, "crop_span_mm": 5.0, "max_correction_mm": 1.5},
    "collection": {"insertions": 3, "samples_per_insertion": 8, "refine_steps": 2, "more_insertions": 1},
    # a threshold no model passes: the cell keeps collecting, training and updating servo.json
    "training": {"max_epochs": 2, "batch_size": 8, "validation_insertions": 1, "rmse_threshold_mm": 1e-6, "max_minutes": 1.0, "final_confidence": None},
    "monitor": {"min_first_point_ratio": 0.0, "max_mean_offset_mm": 100.0},
}


@dataclass
class KillReport:
    kills: Counter[str] = field(default_factory=Counter)  # phase -> kills that hit it
    unseen: Counter[str] = field(default_factory=Counter)  # phase asked for, not reached in time: killed anyway
    violations: list[str] = field(default_factory=list)
    final_run_ok: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"kills": sum(self.kills.values()), "by_phase": dict(self.kills), "phase_not_reached": dict(self.unseen),
                "violations": self.violations, "final_run_ok": self.final_run_ok}


def quick_recipe(source: Path, out: Path) -> Path:
    data = deep_merge(yaml.safe_load(source.read_text(encoding="utf-8")), QUICK_LEARNING)
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out


def check_invariants(component_dir: Path) -> list[str]:
    """What must hold after any crash, once a restart has opened the dataset (which drops an
    unfinished insertion and brings the index up to date)."""
    problems: list[str] = []
    dataset = Dataset(component_dir / DATASET_DIR).open()
    ids = dataset.insertion_ids()
    if dataset.indexed_insertions() != ids:
        problems.append(f"index.json lists {dataset.indexed_insertions()}, the dataset holds {ids}")
    if list(dataset.root.glob(".pending-*")):
        problems.append("an unfinished insertion survived the restart")
    for insertion in ids:
        try:
            labels = dataset.labels(insertion)
        except DatasetError as exc:
            problems.append(f"insertion {insertion}: {exc}")
            continue
        missing = [e["image"] for e in labels["samples"] if not (dataset.insertions_dir / f"{insertion:06d}" / e["image"]).is_file()]
        if missing or not labels["samples"]:
            problems.append(f"insertion {insertion}: {len(missing)} crops missing of {len(labels['samples'])}")
    state_path = component_dir / SERVO_STATE_FILE
    if state_path.exists():
        try:
            state = json.loads(state_path.read_text(encoding="utf-8"))
            if state.get("model") and not (component_dir / state["model"]).is_file():
                problems.append(f"servo.json names {state['model']}, which does not exist")
        except json.JSONDecodeError as exc:
            problems.append(f"servo.json does not parse: {exc}")
    collected: Counter[int] = Counter()
    for run_dir in sorted((component_dir / RUNS_DIR).glob("*")):
        problems += _check_run(run_dir, collected)
    twice = [i for i, n in collected.items() if n > 1]
    if twice:
        problems.append(f"insertions {twice} are counted by more than one cycle")
    unknown = sorted(set(collected) - set(ids))
    if unknown:
        problems.append(f"cycles name collected insertions {unknown} that are not in the dataset")
    return problems


def _check_run(run_dir: Path, collected: Counter[int]) -> list[str]:
    summary_path, events_path = run_dir / SUMMARY_FILE, run_dir / EVENTS_FILE
    if not summary_path.exists():
        return []
    try:
        records = json.loads(summary_path.read_text(encoding="utf-8"))["records"]
    except (json.JSONDecodeError, KeyError) as exc:
        return [f"{summary_path}: does not parse ({exc})"]
    problems = []
    indices = [int(r["index"]) for r in records]
    if indices and indices != list(range(indices[0], indices[0] + len(indices))):
        problems.append(f"{summary_path}: cycle indices {indices} are not one each, in order")
    finished = []
    if events_path.exists():
        for line in events_path.read_text(encoding="utf-8").splitlines():
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue  # the last line of a killed writer may be cut: the log is not the record
            if event.get("event") == "cycle_finished":
                finished.append(int(event["index"]))
    if not set(finished) <= set(indices):
        problems.append(f"{summary_path}: finished cycles {sorted(set(finished) - set(indices))} are missing")
    for record in records:
        if record.get("collected_insertion") is not None:
            collected[int(record["collected_insertion"])] += 1
    return problems


def _trigger(phase: str, component_dir: Path, started: float, rng: np.random.Generator) -> Callable[[], bool]:
    """When to kill: a condition seen on disk (no hooks in the cell), or a random moment."""
    dataset = component_dir / DATASET_DIR
    at = started + float(rng.uniform(0.5, 12.0))
    committed, trainings, servo_written = _count(dataset / "insertions"), _count(component_dir / MODELS_DIR), _mtime(component_dir / SERVO_STATE_FILE)

    def newest_run() -> Path | None:
        runs = sorted((component_dir / RUNS_DIR).glob("*"), key=lambda p: p.name)
        return runs[-1] if runs else None

    conditions: dict[str, Callable[[], bool]] = {
        "random": lambda: time.monotonic() >= at,
        "spiral": lambda: time.monotonic() >= at and not list(dataset.glob(".pending-*")),
        "collection": lambda: bool(list(dataset.glob(".pending-*"))),
        "commit": lambda: _count(dataset / "insertions") > committed or bool(list(dataset.glob(".index.json.*"))),
        "training": lambda: _count(component_dir / MODELS_DIR) > trainings,
        "servo_update": lambda: bool(list(component_dir.glob(f".{SERVO_STATE_FILE}.*"))) or _mtime(component_dir / SERVO_STATE_FILE) != servo_written,
        "summary_rewrite": lambda: (run := newest_run()) is not None and bool(list(run.glob(".summary.json.*"))),
    }
    return conditions[phase]


def _count(directory: Path) -> int:
    return sum(1 for _ in directory.iterdir()) if directory.is_dir() else 0


def _mtime(path: Path) -> int | None:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return None


def _training_processes(component_dir: Path) -> list[int]:
    """Trainings (models.train) still running on this component's dataset."""
    marker = str(component_dir / DATASET_DIR).encode()
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes()
        except OSError:
            continue
        if b"models.train" in cmdline and marker in cmdline:
            found.append(int(proc.name))
    return found


def run_kill_harness(
    recipe: Path, cell: Path, workspace: Path, kills: int, seed: int, phase_timeout_s: float = 40.0,
    on_kill: Callable[[int, str, bool], None] | None = None,
) -> KillReport:
    rng = np.random.default_rng(seed)
    name = yaml.safe_load(recipe.read_text(encoding="utf-8"))["name"]
    component_dir = workspace / name
    report = KillReport()
    base = [sys.executable, "-m", "cell.cli.main", "run", str(recipe), "--cell", str(cell), "--workspace", str(workspace),
            "--initial-error-mm", "0.5"]
    for k in range(kills):
        phase = PHASES[k % len(PHASES)]
        process = subprocess.Popen([*base, "--insertions", "40", "--seed", str(seed * 100_000 + k)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        started = time.monotonic()
        condition = _trigger(phase, component_dir, started, rng)
        seen = False
        while time.monotonic() - started < phase_timeout_s and process.poll() is None:
            if condition():
                seen = True
                break
            time.sleep(0.0005)
        if seen and phase in ("random", "spiral", "collection", "training"):
            time.sleep(float(rng.uniform(0.0, 0.3)))  # somewhere inside the phase, not only at its start
        if process.poll() is not None and process.returncode != 0:
            report.violations.append(f"kill {k} ({phase}): the run exited by itself with code {process.returncode}")
        process.send_signal(signal.SIGKILL)
        process.wait()
        (report.kills if seen else report.unseen)[phase] += 1
        deadline = time.monotonic() + 10
        while _training_processes(component_dir) and time.monotonic() < deadline:
            time.sleep(0.01)
        orphans = _training_processes(component_dir)
        if orphans:
            report.violations.append(f"kill {k} ({phase}): trainings {orphans} outlived their run")
            for pid in orphans:
                os.kill(pid, signal.SIGKILL)
        problems = check_invariants(component_dir)
        report.violations += [f"kill {k} ({phase}): {p}" for p in problems]
        if on_kill is not None:
            on_kill(k, phase, seen)
    final = subprocess.run([*base, "--insertions", "2", "--seed", str(seed), "--no-snapshots"], capture_output=True, text=True)
    report.final_run_ok = final.returncode == 0 and not (component_dir / WRITER_LOCK).read_text().strip()
    if final.returncode != 0:
        report.violations.append(f"the run after the last kill failed: {final.stderr.strip().splitlines()[-1:]}")
    report.violations += [f"after the final run: {p}" for p in check_invariants(component_dir)]
    return report
