"""The simulator's truth beside what the controller saw: for summaries and evaluation, never for leaves."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from core.crops import CropGeometry
from core.geometry import MM, Vector, inplane_distance
from core.workspace import write_json_atomic

TRUTH_FILE = "truth.json"


class SimTruthRecorder:
    """Answers from the sim's true centred TCP of the part in hand (see `core.truth.TruthRecorder`)."""

    def __init__(self, true_centre: Callable[[], Vector | None], direction: Vector,
                 insertable: Callable[[], bool | None] | None = None, grasped_centre: Callable[[], Vector | None] | None = None,
                 exposed_at: Callable[[str, float], Vector | None] | None = None) -> None:
        self._true_centre = true_centre  # now: the part may have slipped in the fingers since the grasp
        self._grasped_centre = grasped_centre or true_centre  # as grasped: what the approach and servoing met
        self._direction = np.asarray(direction, dtype=float)
        self._insertable = insertable
        self._exposed_at = exposed_at  # where the tool really was while a frame was exposed, by camera and stamp

    def part_insertable(self) -> bool | None:
        return None if self._insertable is None else self._insertable()

    def error_mm(self, tcp_position: Vector) -> float | None:
        centre = self._grasped_centre()
        if centre is None:
            return None
        return inplane_distance(np.asarray(tcp_position, dtype=float) - centre, self._direction) / MM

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
