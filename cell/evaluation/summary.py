"""What `cell evaluate` reports: per component and overall, per mode, beside the paper's numbers."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cell.running.records import aggregate
from core.workspace import METRICS_FILE, MODELS_DIR, RUNS_DIR, SERVO_STATE_FILE, SUMMARY_FILE

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
PAPER_COMPONENTS = ("ph", "led", "c1", "dsub", "c2")
# Published in the paper (Table I and section IV-B); 10 trials per component and mode.
PAPER: dict[str, Any] = {
    "mean_time_s": {
        "vs": {"ph": 1.7, "led": 1.8, "c1": 2.0, "dsub": 1.7, "c2": 2.3, "avg": 1.9},
        "no_vs": {"ph": 11.8, "led": 47.5, "c1": 42.7, "dsub": 11.3, "c2": 47.8, "avg": 32.2},
    },
    "insertions_per_mode": 50,
    "successes": {"vs": 50, "no_vs": 48},
    "center_hits": {"vs": 41, "no_vs": 5},
    "mean_residual_after_servo_mm": 0.03,
    "time_split_vs_s": {"capture": 0.5, "inference": 0.4, "motion": 0.4, "spiral_search": 0.6},
    "configuration_minutes": {"collection": 10, "training": 15},
}
TIME_PARTS = ("capture", "inference", "motion", "spiral_search", "other")
MODE_DESCRIPTIONS = {
    "no_vs": "spiral search alone",
    "vs": "servo iterations as the recipe says (its servo.mode), then spiral search",
    "vs_continuous": "continuous servoing (captures while the arm moves), then spiral search",
    "vs_stop_and_go": "stop-and-go servoing (the arm at rest for every capture), then spiral search",
    "paper_vs": "the paper's Algorithm 1 on the same cell and model: every servo iteration, cameras one after the other, then spiral search",
}


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def mode_statistics(records: list[dict[str, Any]]) -> dict[str, Any]:
    stats = aggregate(records)
    stats.pop("with_servo", None)
    stats.pop("without_servo", None)
    successes = [r for r in records if r["success"]]
    residuals = [r["residual_after_servo_mm"] for r in records if r.get("residual_after_servo_mm") is not None]
    stats["mean_residual_after_servo_mm"] = _mean(residuals)
    stats["servo_used"] = sum(1 for r in records if r.get("servo_used"))
    stats["servo_refused"] = sum(1 for r in records if r.get("servo_refused"))
    splits = [r["time_split_s"] for r in successes if r.get("time_split_s")]
    stats["mean_time_split_s"] = {part: _mean([s[part] for s in splits]) for part in TIME_PARTS} if splits else None
    return stats


def _pair_mismatches(trials: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Trials whose modes did not start from the same sampled error and the same grasp as spiral
    search alone."""
    mismatches = []
    reference = trials["no_vs"]
    for mode, records in trials.items():
        if mode == "no_vs":
            continue
        for a, b in zip(reference, records, strict=False):
            if _pair_key(a) != _pair_key(b):
                mismatches.append({"index": a["index"], "no_vs": _pair_key(a), mode: _pair_key(b)})
        if len(reference) != len(records):
            mismatches.append({"index": None, "no_vs_trials": len(reference), f"{mode}_trials": len(records)})
    return mismatches


def _pair_key(record: dict[str, Any]) -> dict[str, Any]:
    return {k: record[k] for k in ("approach_offset_mm", "true_initial_error_mm", "grasp_attempts")}


def summarize(
    results: dict[str, Any], options: Any, cell_path: Path, order: list[str], profile: str | None = None,
    tolerances: str | None = None,
) -> dict[str, Any]:
    components: dict[str, Any] = {}
    modes = [mode for mode in MODE_DESCRIPTIONS if all(mode in results[name]["trials"] for name in order)]
    every: dict[str, list[dict[str, Any]]] = {mode: [] for mode in modes}
    mismatches: list[dict[str, Any]] = []
    for name in order:
        trials = {mode: results[name]["trials"][mode] for mode in modes}
        for mode in every:
            every[mode].extend(trials[mode])
        component_mismatches = _pair_mismatches(trials)
        mismatches.extend({"component": name, **m} for m in component_mismatches)
        per_mode = {mode: mode_statistics(trials[mode]) for mode in modes}
        components[name] = {
            "configuration": results[name]["configuration"],
            "pairs_identical": not component_mismatches,
            "ratio_no_vs_to_vs": _ratio(per_mode["no_vs"]["mean_time_s"], per_mode["vs"]["mean_time_s"]),
            **per_mode,
            "records": trials,
        }
    overall: dict[str, Any] = {mode: mode_statistics(records) for mode, records in every.items()}
    for mode in every:
        means = [components[n][mode]["mean_time_s"] for n in order if components[n][mode]["mean_time_s"] is not None]
        overall[mode]["mean_of_component_means_s"] = _mean(means)
    overall["ratio_no_vs_to_vs"] = _ratio(overall["no_vs"]["mean_time_s"], overall["vs"]["mean_time_s"])
    overall["pairs_identical"] = not mismatches
    return {
        "schema": SCHEMA_VERSION,
        "protocol": {
            "trials_per_mode": options.trials,
            "error_radius_mm": options.error_radius_mm,
            "seed": options.seed,
            "cell": str(cell_path),
            "profile": profile,
            "tolerances": tolerances,
            "modes": {mode: MODE_DESCRIPTIONS[mode] for mode in modes},
            "servo_mode": {name: results[name].get("servo_mode") for name in order},  # what "vs" ran, per component
            "time": "cell clock, from the TCP above the hole at the sampled error to the successful insertion",
        },
        "components": components,
        "overall": overall,
        "pair_mismatches": mismatches,
        "paper": PAPER,
    }


def _ratio(no_vs: float | None, vs: float | None) -> float | None:
    return no_vs / vs if no_vs is not None and vs else None


def _readable_json(directory: Path, pattern: str) -> Iterator[tuple[Path, dict[str, Any]]]:
    for path in sorted(directory.glob(pattern)):
        try:
            yield path, json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            logger.warning("%s: unreadable (%s); left out of the configuration time", path, exc)


def configuration_report(component_dir: Path, configured_now: bool, wall_s: float | None) -> dict[str, Any]:
    """How long this component took to configure itself, from what the workspace recorded: the
    collecting cycles on the cell clock, every training on the wall clock."""
    collection_cycles, collection_s, spiral_cycles = 0, 0.0, 0
    for _, summary in _readable_json(component_dir / RUNS_DIR, f"*/{SUMMARY_FILE}"):
        if not summary.get("learning", False):
            continue
        for record in summary.get("records", []):
            if record.get("collected_insertion") is not None:
                collection_cycles += 1
                collection_s += float(record["cycle_time_s"])
            elif not record.get("servo_used"):
                spiral_cycles += 1
    trainings = []
    for metrics_path, metrics in _readable_json(component_dir / MODELS_DIR, f"*/{METRICS_FILE}"):
        trainings.append({"model": metrics_path.parent.name, "train_seconds": metrics.get("train_seconds"),
                          "val_rmse_mm": metrics.get("val_rmse_mm"), "epochs_run": metrics.get("epochs_run"),
                          "networks": metrics.get("ensemble_members", 1), "extended": metrics.get("extended_from") is not None})
    state_path = component_dir / SERVO_STATE_FILE
    state = json.loads(state_path.read_text(encoding="utf-8")) if state_path.is_file() else {}
    return {
        "configured_now": configured_now,
        "configuration_wall_s": None if wall_s is None else round(wall_s, 1),
        "collected_insertions": collection_cycles,
        "collection_cell_s": round(collection_s, 1),
        "spiral_cycles_besides_collection": spiral_cycles,
        "trainings": trainings,
        "training_wall_s": round(sum(float(t["train_seconds"] or 0.0) for t in trainings), 1),
        "model": state.get("model"),
        "val_rmse_mm": state.get("val_rmse_mm"),
    }
