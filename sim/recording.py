"""The simulator's truth beside what the controller saw: for summaries and evaluation, never for leaves."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from core.crops import CropGeometry
from core.geometry import MM, Vector, inplane_basis, inplane_distance
from core.workspace import write_json_atomic

TRUTH_FILE = "truth.json"


class SimTruthRecorder:
    """Answers from the sim's true centred TCP of the part in hand (see `core.truth.TruthRecorder`)."""

    def __init__(self, true_centre: Callable[[], Vector | None], direction: Vector,
                 insertable: Callable[[], bool | None] | None = None, grasped_centre: Callable[[], Vector | None] | None = None,
                 exposed_at: Callable[[str, float], Vector | None] | None = None,
                 grasped_region: Callable[[], Vector | None] | None = None, region_step_m: float = 0.0) -> None:
        self._true_centre = true_centre  # now: the part may have slipped in the fingers since the grasp
        self._grasped_centre = grasped_centre or true_centre  # as grasped: what the approach and servoing met
        self._direction = np.asarray(direction, dtype=float)
        self._insertable = insertable
        self._exposed_at = exposed_at  # where the tool really was while a frame was exposed, by camera and stamp
        self._grasped_region = grasped_region  # the TCP positions (K, 3) at which the part as grasped inserts
        self._region_step_m = region_step_m  # the grid those positions lie on

    def part_insertable(self) -> bool | None:
        return None if self._insertable is None else self._insertable()

    def error_mm(self, tcp_position: Vector) -> float | None:
        centre = self._grasped_centre()
        if centre is None:
            return None
        return inplane_distance(np.asarray(tcp_position, dtype=float) - centre, self._direction) / MM

    def success_region(self, tcp_position: Vector) -> dict[str, float] | None:
        region = None if self._grasped_region is None else self._grasped_region()
        if region is None or len(region) == 0:
            return None
        return region_figures(region, np.asarray(tcp_position, dtype=float), self._direction, self._region_step_m)

    def write_label_truth(self, insertion_dir: Path, labels: Mapping[str, Any], crops: Mapping[str, CropGeometry]) -> None:
        centre = self._true_centre()
        if centre is None:
            return
        origin = np.asarray(labels["label_origin_mm"]) * MM
        entries = []
        for entry in labels["samples"]:
            geometry = crops[entry["camera"]]
            position = self._true_position(entry) if self._exposed_at is not None else None
            if position is None:  # as labelled: the commanded sample position
                position = origin + np.asarray(entry["offset_mm"]) * MM
            q_true = float((centre - position) @ geometry.error_direction)
            entries.append({"sample": entry["sample"], "camera": entry["camera"], "q_true_mm": q_true / MM,
                            "y_true": q_true * geometry.focal_px / (geometry.size_px * geometry.depth_m)})
        truth = {"true_centre_mm": [float(v) / MM for v in centre], "positions": "at exposure" if self._exposed_at is not None else "as labelled",
                 "label_origin_error_mm": inplane_distance(origin - centre, self._direction) / MM, "samples": entries}
        write_json_atomic(insertion_dir / TRUTH_FILE, truth)

    def _true_position(self, entry: Mapping[str, Any]) -> Vector | None:
        capture = entry.get("capture") or {}
        stamp = capture.get("timestamp_s")
        assert self._exposed_at is not None
        return None if stamp is None else self._exposed_at(str(entry["camera"]), float(stamp))


def region_figures(region: Vector, tcp_position: Vector, direction: Vector, step_m: float) -> dict[str, float]:
    """A success region (TCP positions on a grid of `step_m`, K x 3) seen from `tcp_position`: its extent
    across its thinnest direction and along the one square to it (the principal axes of its points, each
    extent plus one grid step), how far the position lies from its centre, how much of that is across the
    thin direction (bent leads leave a lens that is thin along the line between the two leads' fits), and
    how far the position lies from the region's nearest point (mm)."""
    basis = inplane_basis(direction)
    points = np.stack([np.asarray(region, dtype=float) @ axis for axis in basis], axis=1)
    here = np.array([float(np.asarray(tcp_position) @ axis) for axis in basis])
    centre = points.mean(axis=0)
    if len(points) > 2:
        _, vectors = np.linalg.eigh(np.cov((points - centre).T))
        thin, long = vectors[:, 0], vectors[:, 1]
    else:
        thin, long = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    offset = here - centre
    return {
        "width_mm": round((float(np.ptp((points - centre) @ thin)) + step_m) / MM, 4),
        "length_mm": round((float(np.ptp((points - centre) @ long)) + step_m) / MM, 4),
        "from_centre_mm": round(float(np.linalg.norm(offset)) / MM, 4),
        "across_mm": round(abs(float(offset @ thin)) / MM, 4),
        "to_region_mm": round(float(np.min(np.linalg.norm(points - here, axis=1))) / MM, 4),
    }
