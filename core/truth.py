"""What only a simulator knows, recorded beside what the controller saw (for evaluation only).

A backend that knows the truth offers a recorder; the runner asks it for figures that go into the
records, and never hands it to a leaf."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from core.crops import CropGeometry
from core.geometry import Pose, Vector
from core.plan import CyclePlan


class TruthRecorder(Protocol):
    def error_mm(self, tcp_position: Vector) -> float | None:
        """In-plane distance of a TCP position from the one that centres the held part's pins on
        their holes; None before any grasp."""
        ...

    def write_label_truth(self, insertion_dir: Path, labels: Mapping[str, Any], crops: Mapping[str, CropGeometry]) -> None:
        """Write the true label of every collected crop beside the self-supervised ones."""
        ...

    def part_insertable(self) -> bool | None:
        """Whether the last grasped part, as it was grasped, could go in at all (None: not known)."""
        ...

    def success_region(self, tcp_position: Vector) -> dict[str, float] | None:
        """The last grasped part's success region as grasped, against a TCP position: its width across
        its thinnest direction and its length, and where the position lies from it (mm; None: the part
        cannot go in, or not known)."""
        ...


@runtime_checkable
class ProvidesTruth(Protocol):
    def truth_recorder(self, plan: CyclePlan) -> TruthRecorder: ...


@runtime_checkable
class CountsParts(Protocol):
    """A simulator that knows where every released part went (the reject bin, or lost)."""

    def part_counts(self) -> dict[str, int]:
        """{"rejected_parts": in the reject bin, "dropped_parts": released anywhere but a hole or the bin}"""
        ...


@runtime_checkable
class KnowsCameraPoses(Protocol):
    """A simulator that knows where its cameras really are (for checking a calibration only)."""

    def true_camera_poses(self) -> dict[str, Pose]: ...
