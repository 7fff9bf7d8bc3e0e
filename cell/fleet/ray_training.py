"""One training on a Ray cluster, run as `python -m cell.fleet.ray_training` beside the cell.

This process is the Ray driver: it packs the dataset (no shared file system is assumed), submits
`models.remote_train.train_packed` with the resources a training needs (a GPU where the cluster
has one), waits, unpacks the model into the model directory and exports it to ONNX here, as a
local training does. The cell's process never imports Ray: it polls this one like the local
trainer's, and ending this process (the run ends, the cell stops) ends the task on the cluster,
which Ray cancels with its driver. Exit codes: 0 done, 2 the training itself failed (its data or
its warm start), 4 the cluster was unreachable or went away (`core.training.EXECUTOR_UNAVAILABLE`)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

from cell.fleet.ray_cluster import TRAINING_CODE, ClusterUnavailable, connect, training_resources, watch_cluster
from core.dataset import Dataset, DatasetError
from core.errors import ModelError
from core.packing import unpack_directory
from core.training import (
    CHECKPOINT,
    DRIVER_ERROR,
    EXECUTOR_UNAVAILABLE,
    TRAINING_FAILED,
    TrainConfig,
    add_training_job_arguments,
    training_job_config,
)
from core.workspace import METRICS_FILE, write_json_atomic

POLL_S = 5.0
QUEUE_ALLOWANCE_S = 600.0  # beyond twice the training's own budget: waiting for a free node, transfers


def _say(**fields: object) -> None:
    print(json.dumps(fields), flush=True)


def _fail(out_dir: Path, message: str) -> None:
    """Why this training failed, where the cell reads it (Ray's own threads also write to the log)."""
    write_json_atomic(out_dir / DRIVER_ERROR, {"error": message})
    print(f"error: {message}", file=sys.stderr, flush=True)


_ending = threading.Lock()  # held by whichever ends this process: the result, or the watch on the cluster


def _lost(out_dir: Path, reason: str) -> None:
    """The cluster went away under a running training: say so and end now (Ray's own threads would
    keep this process waiting for a minute)."""
    if not _ending.acquire(blocking=False):
        return
    _fail(out_dir, f"Ray cluster went away during the training ({reason})")
    os._exit(EXECUTOR_UNAVAILABLE)


def _end(code: int) -> None:
    """End without Ray's shutdown, which waits on a cluster that may be gone by now."""
    if not _ending.acquire(blocking=False):
        threading.Event().wait()  # the watch is ending this process already
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run(address: str, dataset_dir: Path, out_dir: Path, config: TrainConfig, gpus: str | int, connect_timeout_s: float) -> int:
    dataset = Dataset(dataset_dir).packed()
    start = config.init_from or config.extend_from
    init_checkpoint = Path(start).read_bytes() if start is not None else None
    ray = connect(address, connect_timeout_s, TRAINING_CODE, log_to_driver=True)
    watch_cluster(address, lambda reason: _lost(out_dir, reason))
    from models.remote_train import train_packed

    resources = training_resources(ray, config.threads, gpus)
    _say(executor="ray", address=address, resources=resources, dataset_bytes=len(dataset))
    task = ray.remote(train_packed).options(**resources)
    ref = task.remote(ray.put(dataset), config.model_dump_json(), init_checkpoint)
    deadline = time.monotonic() + 2 * config.training.max_minutes * 60 * config.training.ensemble_members + QUEUE_ALLOWANCE_S
    try:
        while not ray.wait([ref], timeout=POLL_S)[0]:
            if time.monotonic() > deadline:
                ray.cancel(ref, force=True)
                raise ClusterUnavailable(f"Ray cluster at {address} returned no model within {deadline:.0f} s")
        result = ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause if isinstance(exc.cause, DatasetError | ModelError) else None
        if cause is None:
            raise
        _fail(out_dir, str(cause))
        return TRAINING_FAILED
    except ray.exceptions.RayError as exc:  # a node, the raylet or the object store went away
        raise ClusterUnavailable(f"Ray cluster at {address} went away during the training ({type(exc).__name__}: {exc})") from None
    unpack_directory(result["model"], out_dir)
    from models.export import export_beside

    exported = export_beside(out_dir / CHECKPOINT)
    metrics = json.loads((out_dir / METRICS_FILE).read_text(encoding="utf-8"))
    _say(done=True, val_rmse_mm=metrics["val_rmse_mm"], onnx=exported, host=result["host"], device=result["device"])
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train a servoing regressor on a Ray cluster.")
    add_training_job_arguments(parser)
    parser.add_argument("--address", required=True)
    parser.add_argument("--gpus", default="auto")
    parser.add_argument("--connect-timeout-s", type=float, default=30.0)
    args = parser.parse_args(argv)
    config = training_job_config(args)
    if config is None:
        return 3
    gpus = args.gpus if args.gpus == "auto" else int(args.gpus)
    try:
        code = run(args.address, args.dataset, args.out, config, gpus, args.connect_timeout_s)
    except ClusterUnavailable as exc:
        _fail(args.out, str(exc))
        code = EXECUTOR_UNAVAILABLE
    _end(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
