"""What a served directory holds: a workspace's components (servo state, models, datasets, runs),
a single run, or an evaluation directory."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from cell.viewer.run_log import is_run_dir
from core.workspace import (
    DATASET_DIR,
    EVENTS_FILE,
    METRICS_FILE,
    MODELS_DIR,
    ONNX_FILE,
    RUNS_DIR,
    SERVO_STATE_FILE,
    SUMMARY_FILE,
)

EVALUATION_FILE = "evaluation.json"
ViewKind = Literal["workspace", "run", "evaluation"]


class ViewerInputError(ValueError):
    """A path the viewer cannot show; the message names it and says what it expected."""


@dataclass(frozen=True)
class ViewTarget:
    kind: ViewKind
    root: Path  # everything the page may read lies under it
    start: Path  # what the page opens on

    def relative(self, path: Path) -> str:
        return path.resolve().relative_to(self.root).as_posix() or "."


def classify(path: Path) -> ViewTarget:
    if not path.exists():
        raise ViewerInputError(f"{path}: no such run directory or workspace")
    if not path.is_dir():
        raise ViewerInputError(f"{path}: not a directory (give a run directory, a workspace or an evaluation directory)")
    path = path.resolve()
    if (path / EVALUATION_FILE).exists():
        return ViewTarget("evaluation", path, path)
    if is_run_dir(path):
        # <workspace>/<component>/runs/<run> or <workspace>/jobs/<job>/runs/<run>: serve the workspace
        parents = path.parents
        if path.parent.name == RUNS_DIR and len(parents) >= 3:
            workspace = parents[2] if parents[2].name != "jobs" else parents[3]
            return ViewTarget("run", workspace, path)
        return ViewTarget("run", path, path)
    if run_dirs(path) or any((child / SERVO_STATE_FILE).exists() for child in path.iterdir() if child.is_dir()):
        return ViewTarget("workspace", path, path)
    raise ViewerInputError(
        f"{path}: neither a run directory (no snapshots.jsonl or events.jsonl), a workspace (no <component>/runs) "
        f"nor an evaluation directory (no {EVALUATION_FILE})"
    )


def run_dirs(root: Path) -> list[Path]:
    """Every run under a workspace, oldest first (run directories are named by their start time)."""
    found = [p for p in root.glob("*/runs/*") if p.is_dir()] + [p for p in root.glob("jobs/*/runs/*") if p.is_dir()]
    return sorted((p for p in found if is_run_dir(p)), key=lambda p: p.name)


def newest_run(root: Path, component: str | None = None) -> Path | None:
    runs = [p for p in run_dirs(root) if component is None or p.parent.parent.name == component]
    return runs[-1] if runs else None


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _run_entry(target: ViewTarget, run: Path) -> dict[str, Any]:
    summary = _read_json(run / SUMMARY_FILE) or {}
    aggregate = summary.get("aggregate") or {}
    cycles = aggregate.get("insertions")
    if cycles is None and (run / EVENTS_FILE).exists():
        cycles = sum(1 for line in (run / EVENTS_FILE).read_text(encoding="utf-8").splitlines() if '"cycle_finished"' in line)
    return {
        "id": target.relative(run), "name": run.name, "cycles": cycles, "complete": bool(summary.get("complete")),
        "successes": aggregate.get("successes"), "mean_time_s": aggregate.get("mean_time_s"),
        "profile": summary.get("profile"),
    }


def gate_thresholds(component_dir: Path) -> dict[str, float]:
    """The gate's thresholds as the servo state recorded them with its last decision."""
    state = _read_json(component_dir / SERVO_STATE_FILE) or {}
    for entry in reversed(state.get("history") or []):
        if "threshold_mm" in entry:
            thresholds = {"final": float(entry["threshold_mm"])}
            if entry.get("provisional_limit_mm") is not None:
                thresholds["provisional"] = float(entry["provisional_limit_mm"])
            return thresholds
    return {}


def workspace_summary(target: ViewTarget) -> dict[str, Any]:
    root = target.root
    components = []
    for component_dir in sorted(p for p in root.iterdir() if p.is_dir() and p.name != "jobs"):
        state = _read_json(component_dir / SERVO_STATE_FILE)
        runs = [p for p in run_dirs(root) if p.parent.parent == component_dir]
        if state is None and not runs:
            continue
        models = []
        for model_dir in sorted((component_dir / MODELS_DIR).glob("*")):
            metrics = _read_json(model_dir / METRICS_FILE)
            if metrics is None:
                continue
            models.append({
                "id": target.relative(model_dir), "name": model_dir.name, "val_rmse_mm": metrics.get("val_rmse_mm"),
                "architecture": metrics.get("architecture"), "input_px": metrics.get("input_px"),
                "train_crops": metrics.get("train_crops"), "train_seconds": metrics.get("train_seconds"),
                "in_use": bool(state and state.get("model") and Path(state["model"]).parent.name == model_dir.name),
                "onnx": (model_dir / ONNX_FILE).exists(),
            })
        index = _read_json(component_dir / DATASET_DIR / "index.json") or {}
        components.append({
            "name": component_dir.name,
            "servo": None if state is None else {k: state.get(k) for k in ("enabled", "stage", "model", "val_rmse_mm",
                                                                           "model_insertions", "required_insertions")},
            "monitor": None if state is None else state.get("monitor_verdict"),
            "dataset_insertions": len(index.get("insertions") or []),
            "models": models,
            "runs": [_run_entry(target, run) for run in runs],
        })
    jobs = [_run_entry(target, run) for run in run_dirs(root) if run.parent.parent.parent.name == "jobs"]
    evaluations = [target.relative(p.parent) for p in sorted(root.glob("**/" + EVALUATION_FILE))]
    return {"root": str(root), "components": components, "job_runs": jobs, "evaluations": evaluations}


def insertion_strip(component_dir: Path, insertion: int, limit: int = 24) -> dict[str, Any]:
    """A collected insertion's first samples: per sample, each camera's image and its label."""
    directory = component_dir / DATASET_DIR / "insertions" / f"{insertion:06d}"
    labels = _read_json(directory / "labels.json")
    if labels is None:
        raise ViewerInputError(f"{directory}: no labels.json (the insertion was not collected or was removed)")
    samples: dict[int, dict[str, Any]] = {}
    for entry in labels.get("samples") or []:
        sample = samples.setdefault(int(entry["sample"]), {"sample": int(entry["sample"]), "offset_mm": entry.get("offset_mm"), "cameras": {}})
        sample["cameras"][entry["camera"]] = {"image": (directory / entry["image"]), "q_mm": entry.get("q_mm")}
    ordered = [samples[k] for k in sorted(samples)]
    return {"insertion": insertion, "total": len(ordered), "samples": ordered[:limit], "crop": labels.get("crop")}
