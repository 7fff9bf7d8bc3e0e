"""Collection in motion, ticked alone against the real simulator after a real spiral insertion: frames
exposed while the arm sweeps, each labelled from the reported pose at its exposure, within the blur and
timing limits, the part put back; stop and go where the cameras report no exposure time."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Access, Status

from behaviors import keys
from behaviors.collect import RefineCenter
from behaviors.collect_in_motion import CollectInMotion, SweepPath
from core.backend_worker import BackendWorker
from core.geometry import MM
from sim.backend import SimBackend
from sim.recording import TRUTH_FILE
from tests.conftest import SIM_CELL, sim_cell_copy
from tests.learning_helpers import make_context
from tests.test_learning_steps import led_inserted, tick

MODERN_CELL = SIM_CELL.with_name("sim-modern.yaml")


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    py_trees.blackboard.Blackboard.clear()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture
def cycle() -> py_trees.blackboard.Client:
    client = py_trees.blackboard.Client(name="test")
    for key, default in keys.CYCLE_KEYS_WITH_DEFAULTS.items():
        client.register_key(key, access=Access.WRITE)
        client.set(key, default)
    return client


def _inserted(cell: Path, cycle: py_trees.blackboard.Client) -> Iterator[tuple[SimBackend, Any, Any, BackendWorker]]:
    for sim, recipe, plan, worker in led_inserted(cell, cycle):
        refine = RefineCenter("RefineCenter", plan, recipe.insertion_tolerance_mm, recipe.collection.refine_steps)
        refine.setup(worker=worker)
        assert tick(refine, worker) == Status.SUCCESS  # the label origin, as the cycle finds it
        yield sim, recipe, plan, worker


@pytest.fixture
def inserted_modern(tmp_path: Path, cycle: py_trees.blackboard.Client) -> Iterator[tuple[SimBackend, Any, Any, BackendWorker]]:
    """A LED inserted by spiral search on the modern profile (0.5 ms exposures), its clock charged with the cell's
    motion and capture alone (the controller's own time, longer under load, is not what these tests time)."""
    changes = {"backend": {"uncertainty": {"grasp_failure_probability": 0.0}, "time_model": {"charge_compute_time": False}}}
    cell = sim_cell_copy(tmp_path / "cell.yaml", changes, base=MODERN_CELL)
    yield from _inserted(cell, cycle)


def _collect(recipe: Any, plan: Any, worker: BackendWorker, tmp_path: Path, samples: int) -> tuple[CollectInMotion, Any]:
    collection = recipe.collection.model_copy(update={"samples_per_insertion": samples, "mode": "in_motion"})
    context = make_context(tmp_path, recipe.model_copy(update={"collection": collection}), plan)
    leaf = CollectInMotion("CaptureAndLabel", plan)
    leaf.setup(worker=worker, servo=context)
    return leaf, context


@pytest.mark.slow
def test_a_sweep_labels_each_frame_from_the_pose_at_its_exposure_within_the_limits(
    inserted_modern: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    sim, recipe, plan, worker = inserted_modern
    leaf, context = _collect(recipe, plan, worker, tmp_path, samples=30)
    started_s = sim.now()
    assert tick(leaf, worker) == Status.SUCCESS, leaf.feedback_message
    took_s = sim.now() - started_s
    assert "part re-inserted" in leaf.feedback_message and sim._held is not None
    labels = context.dataset.labels(0)
    samples = labels["samples"]
    assert len(samples) == 30 * len(context.crops)
    collection = context.recipe.collection
    assert all(sample["capture"]["labelled_from"] == "pose_at_exposure" for sample in samples)
    assert all(sample["capture"]["blur_mm"] <= collection.max_blur_mm for sample in samples)
    # the sweep's speed: the timing limit binds on this profile (0.005 mm over RTDE's 0.58 ms), not the blur
    assert max(float(np.linalg.norm(sample["offset_mm"])) for sample in samples) > 0.5, "the sweep left the origin"
    frames = sorted({sample["capture"]["timestamp_s"] for sample in samples})
    assert frames == sorted(frames) and len(frames) == 30 * len(context.crops)
    # no frame waited for the arm to stop: far less cell time than a stop-and-go sample's rest, move and capture
    assert took_s < 30 * 0.05, took_s
    # against the simulator's truth, where the tool really was mid-exposure
    sim.truth_recorder(plan).write_label_truth(tmp_path, labels, context.crops)
    truth = json.loads((tmp_path / TRUTH_FILE).read_text())
    assert truth["positions"] == "at exposure"
    centre = np.asarray(truth["true_centre_mm"])
    origin = np.asarray(labels["label_origin_mm"])
    origin_error = float(np.linalg.norm((origin - centre)[:2]))
    errors = [sample["q_mm"] - true["q_true_mm"] for sample, true in zip(samples, truth["samples"], strict=True)]
    assert math.sqrt(float(np.mean(np.square(errors)))) < origin_error + 3 * collection.max_pose_error_mm


def test_the_rosette_stays_inside_the_samples_distribution_and_moves_smoothly() -> None:
    path = SweepPath(np.zeros(3), (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), np.array([0, 0, 1.0]), 1.0 * MM,
                     0.05 * MM, 1.0 * MM, 8.6 * MM, (0.3, 1.1, 2.0))
    times = np.linspace(0.0, 5.0, 5001)
    points = np.array([path.at(t) for t in times])
    assert np.all(np.hypot(points[:, 0], points[:, 1]) <= 1.0 * MM + 1e-12)
    assert np.all(points[:, 2] >= -1e-12) and np.all(points[:, 2] <= 0.95 * MM + 1e-12)
    step = times[1] - times[0]
    speeds = np.linalg.norm(np.diff(points, axis=0), axis=1) / step
    assert speeds.max() <= 8.6 * MM * 1.001
    accelerations = np.linalg.norm(np.diff(points, 2, axis=0), axis=1) / step**2
    assert accelerations.max() < 0.2  # m/s^2: a fiftieth of a g, no corner for the arm's structure to ring on
    assert np.ptp(points[:, 0]) > 1.5 * MM and np.ptp(points[:, 1]) > 1.5 * MM  # it reaches across the disc


@pytest.mark.slow  # 6 s: a whole collected cycle
def test_cameras_without_an_exposure_time_collect_stop_and_go(
    inserted_modern: tuple[SimBackend, Any, Any, BackendWorker], cycle: py_trees.blackboard.Client, tmp_path: Path
) -> None:
    sim, recipe, plan, worker = inserted_modern
    leaf, context = _collect(recipe, plan, worker, tmp_path, samples=4)
    capture = sim.capture

    def no_exposure(windows: Any, settle_to_mm: Any = None) -> Any:
        frames = capture(windows, settle_to_mm)
        return {name: type(frame)(frame.camera, frame.image, frame.window, frame.timestamp_s, frame.received_s, 0.0)
                for name, frame in frames.items()}

    sim.capture = no_exposure  # type: ignore[method-assign]
    assert tick(leaf, worker) == Status.SUCCESS, leaf.feedback_message
    samples = context.dataset.labels(0)["samples"]
    assert len(samples) == 4 * len(context.crops)
    assert all(sample["capture"]["labelled_from"] == "pose_at_rest" for sample in samples)
