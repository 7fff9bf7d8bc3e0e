"""Benchmarks (not tests): servo-iteration latency on this machine."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from cell.running.backends import create_backend
from core.backend_worker import BackendWorker
from core.cell_config import CellConfig
from core.crops import cut_crop, servo_views
from core.dataset import CropParameters, Dataset
from core.plan import plan_for
from core.predictor import Predictor
from core.recipe import Recipe
from core.servo_geometry import denormalize, solve_inplane_error
from models.loading import load_for_recipe


def _stats(samples: list[float]) -> dict[str, float]:
    values = np.asarray(samples) * 1e3
    return {"median_ms": round(float(np.median(values)), 2), "p95_ms": round(float(np.percentile(values, 95)), 2),
            "mean_ms": round(float(values.mean()), 2)}


def _hold_part_above_hole(backend: Any, plan: Any) -> None:
    backend.move_linear(plan.feeder_pick)
    backend.gripper_close()
    backend.move_linear(plan.hover)


def servo_latency(recipe: Recipe, recipe_path: Path, cell: CellConfig, cell_path: Path, model: Predictor | None,
                  iterations: int = 50) -> dict[str, Any]:
    """Wall time of one servo iteration's parts: render both cameras (sim), cut both crops, one
    batched forward pass over both crops, least squares. Robot motion is not included."""
    backend = create_backend(cell, cell_path, {recipe_path: recipe}, np.random.default_rng(0))
    plan = plan_for(recipe, cell)
    views = servo_views(cell, recipe, plan)
    cameras, crops, windows = views.cameras, views.crops, views.windows
    if model is None:
        import tempfile

        import torch

        from core.dataset import CropParameters
        from models.regressor import Y_SCALE, build_regressor

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "untrained.pt"
            metadata = {"architecture": recipe.training.architecture, "y_scale": Y_SCALE, "recipe_hash": recipe.appearance_hash(),
                        "crop": CropParameters.of(recipe).as_dict()}
            torch.save({"metadata": metadata, "state_dict": build_regressor(recipe.training.architecture, "none", 1, recipe.training.input_px).state_dict()}, path)
            model = load_for_recipe(path, recipe)
    worker = BackendWorker(backend)
    worker.start()
    try:
        worker.call(lambda b: b.connect())
        worker.call(lambda b: _hold_part_above_hole(b, plan))
        worker.call(lambda b: b.capture(windows))  # shader compilation happens once per process
        timings: dict[str, list[float]] = {"render": [], "crop": [], "inference": [], "solve": [], "total": []}
        for _ in range(iterations):
            t0 = time.perf_counter()
            frames = worker.call(lambda b: b.capture(windows))
            t1 = time.perf_counter()
            cut = [cut_crop(frames[n], cameras[n], crops[n]) for n in crops]
            t2 = time.perf_counter()
            y = model.predict(cut)
            t3 = time.perf_counter()
            q = [float(denormalize(float(y_j), crops[n].focal_px, crops[n].size_px, crops[n].depth_m)) for n, y_j in zip(crops, y, strict=True)]
            solve_inplane_error([crops[n].error_direction for n in crops], q)
            t4 = time.perf_counter()
            for key, value in zip(timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0), strict=True):
                timings[key].append(value)
    finally:
        worker.call(lambda b: b.disconnect())
        worker.shutdown()
    return {
        "architecture": model.metadata["architecture"], "crop_px": recipe.servo.crop_size_px, "cameras": len(crops),
        "iterations": iterations, **{key: _stats(values) for key, values in timings.items()},
    }


def inference_runtimes(model: Any, dataset: Dataset, crop: CropParameters, onnx_path: Path,
                       pairs: int = 100, threads: int = 2) -> dict[str, Any]:
    """torch against ONNX Runtime on the component's own crops, two per batch as servoing sends
    them: latency of each and the largest difference between their predictions of y."""
    from models.data import load_tensors
    from models.export import OnnxServoModel, export_onnx

    export_onnx(model, onnx_path, crop.size_px)
    onnx_model = OnnxServoModel(onnx_path, model.metadata, threads)
    images = load_tensors(dataset, dataset.samples(crop)[: 2 * pairs], crop).images.numpy()
    batches = [[images[i], images[i + 1]] for i in range(0, len(images) - 1, 2)]
    timings: dict[str, list[float]] = {"torch": [], "onnxruntime": []}
    largest = 0.0
    for runner in (model, onnx_model):  # warm both up first
        runner.predict(batches[0])
    for batch in batches:
        y_torch = model.predict(batch)
        timings["torch"].append(model.last_inference_s)
        y_onnx = onnx_model.predict(batch)
        timings["onnxruntime"].append(onnx_model.last_inference_s)
        largest = max(largest, float(np.max(np.abs(y_torch - y_onnx))))
    return {"batches": len(batches), "crops_per_batch": 2, "threads": threads,
            **{name: _stats(values) for name, values in timings.items()}, "max_abs_y_difference": largest}
