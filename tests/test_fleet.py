"""A line of cells, on this machine: a Ray cluster on 127.0.0.1 (a head and one worker node, each
its own processes) and an MLflow tracking store in a temporary directory. The cell trains through
the cluster, goes on by spiral search when the cluster is killed, evaluates through it with the
local run's records, and registers the models it switches on (drift retrains as the next version)."""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from cell.cli.main import app
from cell.evaluation.trials import modes_for
from cell.fleet.ray_cluster import ClusterUnavailable, training_resources
from cell.running.runner import CycleRunner, RunOptions
from cell.running.status import component_status
from core.cell_config import load_cell_config
from core.errors import ConfigError
from core.recipe import load_recipe
from core.workspace import Workspace
from tests.conftest import deep_update, wait_for
from tests.test_continuous_learning import DRIFT

if importlib.util.find_spec("ray") is None or importlib.util.find_spec("mlflow") is None:  # not imported here: the
    pytest.skip("the fleet extra is not installed", allow_module_level=True)  # cell imports Ray as it would

# figures the host measures (compute time; the capture time it is taken from): they differ between any two runs
LONG_TRAINING = {"training": {"max_epochs": 500, "patience": None, "max_minutes": 3.0}}
HOST_MEASURED = ("inference_s", "capture_s", "time_split_s", "mean_time_split_s", "phases", "phase_s")


@contextmanager
def local_cluster(workers: int = 1, worker_cpus: int = 2) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """`python -m cell.fleet.local_cluster` in a process group of its own; killed (SIGKILL, the whole
    group: head, worker node, their workers) on the way out."""
    process = subprocess.Popen([sys.executable, "-m", "cell.fleet.local_cluster", "--workers", str(workers),
                                "--worker-cpus", str(worker_cpus)], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert process.stdout is not None
        address = next((line.strip().removeprefix("address=") for line in process.stdout if line.startswith("address=")), None)
        assert address is not None and address.startswith("127.0.0.1:"), f"the cluster did not start (exit {process.poll()})"
        yield address, process
    finally:
        kill_cluster(process)


def kill_cluster(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    with local_cluster() as (address, _process):
        yield address


def fleet_cell(write_cell: Callable[..., Path], tmp_path: Path, address: str, **changes: Any) -> Path:
    tracking = {"uri": f"sqlite:///{tmp_path / 'mlflow.db'}", "artifact_location": str(tmp_path / "mlflow-artifacts")}
    return write_cell(deep_update({"trainer": {"executor": "ray", "ray": {"address": address}}, "tracking": tracking}, changes))


def untrained_copy(trained: Path, tmp_path: Path) -> Path:
    """The trained LED's collected insertions, without its models: the gate trains at once."""
    workspace = tmp_path / "ws"
    shutil.copytree(trained / "led" / "dataset", workspace / "led" / "dataset")
    return workspace


def events_of(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]


def run_cell(recipe: Path, cell: Path, workspace: Path, options: RunOptions,
             on_cycle: Callable[[dict[str, Any], str | None], None] | None = None) -> tuple[Path, list[dict[str, Any]]]:
    result = CycleRunner(load_recipe(recipe), recipe, load_cell_config(cell), cell, Workspace(workspace), options, on_cycle).run()
    return result.run_dir, result.records


def registry(cell: Path) -> Any:
    from mlflow import MlflowClient

    config = load_cell_config(cell)
    assert config.tracking is not None
    return MlflowClient(tracking_uri=config.tracking.uri, registry_uri=config.tracking.uri), f"{config.name}.led"


@pytest.mark.slow
def test_a_training_through_ray_switches_servoing_on_is_registered_and_a_drift_retrain_is_the_next_version(
    cluster: str, trained_led: tuple[Path, Path], tmp_path: Path, write_cell: Callable[..., Path],
) -> None:
    recipe, trained = trained_led
    workspace, cell = untrained_copy(trained, tmp_path), fleet_cell(write_cell, tmp_path, cluster)
    run_dir, records = run_cell(recipe, cell, workspace, RunOptions(insertions=40, seed=11, initial_error_mm=0.3,
                                                                    record_snapshots=False, until_servo_enabled=True))
    names = [event["event"] for event in events_of(run_dir)]
    assert "training_started" in names and "servo_enabled" in names, names
    assert records[-1]["success"] and len(records) < 40
    state = json.loads((workspace / "led" / "servo.json").read_text())
    model_dir = workspace / "led" / Path(state["model"]).parent
    log = (model_dir / "training.log").read_text()
    submitted = json.loads(next(line for line in log.splitlines() if line.startswith('{"executor": "ray"')))
    assert submitted["address"] == cluster and submitted["resources"] == {"num_cpus": 2.0}, "the worker node's CPUs, no GPU there"
    assert (model_dir / "model.pt").is_file() and json.loads((model_dir / "metrics.json").read_text())["val_rmse_mm"] <= 0.2

    client, name = registry(cell)
    first = client.get_model_version_by_alias(name, "servo")
    assert state["registered"] == {"name": name, "version": str(first.version), "alias": "servo", "model_dir": str(model_dir)}
    assert str(first.version) == "1" and first.tags["servocell.stage"] == "final"
    assert first.tags["servocell.reason"] == "first model of the component"
    run = client.get_run(first.run_id)
    epochs = json.loads((model_dir / "metrics.json").read_text())["epochs_run"]
    assert len(client.get_metric_history(run.info.run_id, "val_rmse_mm")) == epochs
    assert run.data.params["training.max_epochs"] == "10" and run.data.tags["servocell.component"] == "led"
    assert {f.path for f in client.list_artifacts(run.info.run_id, "model")} >= {"model/model.pt", "model/metrics.json"}
    assert component_status(workspace / "led").registry == f"{name} v1 @servo"
    status = CliRunner().invoke(app, ["status", str(workspace)])
    assert status.exit_code == 0 and "@servo" in status.output, status.output  # the table's registry column

    # the camera moves: the monitor declares drift, servoing goes off, one more insertion, a model
    # trained through the cluster on it: the registry's next version, and why
    drift_recipe = tmp_path / "led-drift.yaml"
    drift_recipe.write_text(yaml.safe_dump(deep_update(yaml.safe_load(recipe.read_text()), DRIFT), sort_keys=False))
    run_dir, records = run_cell(drift_recipe, cell, workspace, RunOptions(
        insertions=20, seed=11, initial_error_mm=0.3, record_snapshots=False, world_changes=("camera_moved@3",),
        until_servo_enabled=True))
    names = [event["event"] for event in events_of(run_dir)]
    assert "drift_detected" in names and "model_registered" in names[names.index("drift_detected"):], names
    assert all(record["success"] for record in records)
    versions = sorted(client.search_model_versions(f"name='{name}'"), key=lambda v: int(v.version))
    assert [str(v.version) for v in versions][:2] == ["1", "2"]
    assert versions[1].tags["servocell.reason"].startswith("retrained after drift (insertions from 6 on")
    state = json.loads((workspace / "led" / "servo.json").read_text())
    if state["enabled"]:
        in_use = str(client.get_model_version_by_alias(name, "servo").version)
        assert state["registered"]["version"] == in_use == str(versions[-1].version)


@pytest.mark.slow
def test_a_cluster_killed_mid_training_leaves_the_cell_inserting_by_spiral_search_with_one_warning(
    trained_led: tuple[Path, Path], tmp_path: Path, write_cell: Callable[..., Path], caplog: pytest.LogCaptureFixture,
) -> None:
    small, trained = trained_led
    recipe = tmp_path / "led-long-training.yaml"  # a training that is still running when the cluster goes
    recipe.write_text(yaml.safe_dump(deep_update(yaml.safe_load(small.read_text()), LONG_TRAINING), sort_keys=False))
    workspace = untrained_copy(trained, tmp_path)
    with local_cluster() as (address, process):
        cell = fleet_cell(write_cell, tmp_path, address)

        def kill_once_training_runs_there(record: dict[str, Any], _snapshot: str | None) -> None:
            logs = list((workspace / "led" / "models").glob("*/training.log"))
            if process.poll() is None and logs and '"epoch"' in logs[0].read_text():
                kill_cluster(process)

        caplog.set_level(logging.INFO)
        run_dir, records = run_cell(recipe, cell, workspace, RunOptions(insertions=10, seed=11, initial_error_mm=0.0,
                                                                        record_snapshots=False), kill_once_training_runs_there)
        assert process.poll() is not None, "the cluster was killed while it trained"
    assert len(records) == 10 and all(r["success"] and not r["servo_used"] for r in records), "spiral search, every cycle"
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    message = warnings[0].getMessage()
    assert "training on 6 insertions was lost: Ray cluster went away during the training" in message and "spiral search" in message
    names = [event["event"] for event in events_of(run_dir)]
    assert names.count("training_executor_lost") == 1 and "training_stopped" not in names, "lost, not ended with the run"
    state = json.loads((workspace / "led" / "servo.json").read_text()) if (workspace / "led" / "servo.json").exists() else {}
    assert not state.get("enabled") and state.get("last_training_failed_at") is None, "the data was never at fault"


def available_cpus(address: str) -> float:
    """What the cluster has free, asked by a driver of its own (as another cell would)."""
    script = ("from cell.fleet.ray_cluster import connect\n"
              f"ray = connect({address!r}, 30.0, ())\n"
              "print(ray.available_resources().get('CPU', 0.0))\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return float(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_run_that_ends_during_a_training_on_the_cluster_ends_the_task_there(
    cluster: str, trained_led: tuple[Path, Path], tmp_path: Path, write_cell: Callable[..., Path],
) -> None:
    small, trained = trained_led
    recipe = tmp_path / "led-long-training.yaml"
    recipe.write_text(yaml.safe_dump(deep_update(yaml.safe_load(small.read_text()), LONG_TRAINING), sort_keys=False))
    workspace, cell = untrained_copy(trained, tmp_path), fleet_cell(write_cell, tmp_path, cluster)
    free_during_the_run: list[float] = []

    def look_while_training(record: dict[str, Any], _snapshot: str | None) -> None:
        if 0.0 not in free_during_the_run:
            free_during_the_run.append(available_cpus(cluster))

    run_dir, records = run_cell(recipe, cell, workspace, RunOptions(insertions=2, seed=11, initial_error_mm=0.0,
                                                                    record_snapshots=False), look_while_training)
    assert 0.0 in free_during_the_run, "the training held the worker node's two CPUs while the run went on"
    assert [e["event"] for e in events_of(run_dir)].count("training_stopped") == 1
    assert wait_for(lambda: available_cpus(cluster) == 2.0, timeout_s=60), "Ray ended the task with its driver"


def test_a_training_asks_the_cluster_for_a_gpu_where_it_has_one_and_never_for_more_cpus_than_a_node_has() -> None:
    class Cluster:
        def __init__(self, *nodes: dict[str, float]) -> None:
            self._nodes = [{"Alive": True, "Resources": resources} for resources in nodes]

        def nodes(self) -> list[dict[str, Any]]:
            return self._nodes

    cpus_only, with_gpu = Cluster({"CPU": 1.0}, {"CPU": 2.0}), Cluster({"CPU": 8.0}, {"CPU": 4.0, "GPU": 1.0})
    assert training_resources(cpus_only, threads=4, gpus="auto") == {"num_cpus": 2.0}
    assert training_resources(with_gpu, threads=2, gpus="auto") == {"num_gpus": 1.0, "num_cpus": 1.0}
    assert training_resources(with_gpu, threads=2, gpus=0) == {"num_cpus": 2.0}
    with pytest.raises(ClusterUnavailable, match="no node with a CPU"):
        training_resources(Cluster({"CPU": 0.0}), threads=2, gpus="auto")


def _without(value: Any, keys: tuple[str, ...]) -> Any:
    if isinstance(value, dict):
        return {k: _without(v, keys) for k, v in value.items() if k not in keys}
    if isinstance(value, list):
        return [_without(v, keys) for v in value]
    return value


@pytest.mark.slow
def test_an_evaluation_through_ray_gives_the_local_runs_records_and_report(
    cluster: str, trained_led: tuple[Path, Path], tmp_path: Path, write_cell: Callable[..., Path],
) -> None:
    recipe, trained = trained_led
    cell = write_cell({"backend": {"time_model": {"charge_compute_time": False}}})  # the cell clock, not the host's
    outputs = {}
    for executor in ("local", "ray"):
        workspace = tmp_path / f"ws-{executor}"
        shutil.copytree(trained, workspace)
        out = tmp_path / f"eval-{executor}"
        result = CliRunner().invoke(app, ["evaluate", str(recipe), "--cell", str(cell), "--trials", "2", "--seed", "3",
                                          "--workspace", str(workspace), "--out", str(out), "--no-snapshots",
                                          "--executor", executor, "--ray-address", cluster])
        assert result.exit_code == 0, result.output
        outputs[executor] = out
        runs = sorted((workspace / "led" / "runs").iterdir())
        assert len(runs) >= 4 and all((run / "summary.json").is_file() for run in runs[-4:]), "each mode's run is in the workspace"
    for mode in modes_for(load_recipe(recipe)):
        local, ray = ([json.loads(line) for line in (outputs[e] / "trials" / "led" / f"{mode}.jsonl").read_text().splitlines()]
                      for e in ("local", "ray"))
        assert len(local) == 2 and _without(ray, HOST_MEASURED) == _without(local, HOST_MEASURED), mode
    local, ray = (json.loads((outputs[e] / "evaluation.json").read_text()) for e in ("local", "ray"))
    assert _without(ray, HOST_MEASURED) == _without(local, HOST_MEASURED)


def test_an_unreachable_cluster_is_one_line_and_a_ray_executor_needs_an_address(
    tmp_path: Path, write_cell: Callable[..., Path], trained_led: tuple[Path, Path],
) -> None:
    recipe, trained = trained_led
    with pytest.raises(ConfigError, match="trainer.ray"):
        load_cell_config(write_cell({"trainer": {"executor": "ray"}}, name="no-address.yaml"))
    shutil.copytree(trained, tmp_path / "ws")
    result = CliRunner().invoke(app, ["evaluate", str(recipe), "--trials", "1", "--workspace", str(tmp_path / "ws"),
                                      "--out", str(tmp_path / "out"), "--executor", "ray", "--ray-address", "127.0.0.1:9"])
    assert result.exit_code == 2 and "Ray cluster at 127.0.0.1:9 is unreachable" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.slow
def test_without_ray_or_a_tracking_uri_neither_ray_nor_mlflow_is_imported(trained_led: tuple[Path, Path], tmp_path: Path) -> None:
    recipe, trained = trained_led
    shutil.copytree(trained, tmp_path / "ws")
    script = (
        "import sys\n"
        "from cell.cli.main import app\n"
        "from typer.testing import CliRunner\n"
        f"result = CliRunner().invoke(app, ['run', {str(recipe)!r}, '--insertions', '1', '--workspace', {str(tmp_path / 'ws')!r},"
        " '--no-snapshots'])\n"
        "assert result.exit_code == 0, result.output\n"
        "print(sorted(m for m in ('ray', 'mlflow') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_a_tracking_server_that_does_not_answer_costs_one_warning_and_never_holds_the_cell(tmp_path: Path) -> None:
    """Against a port nothing listens on (MLflow retries for minutes): the calls return at once, the
    run's end waits only its limit, warns once, and the process exits without waiting for MLflow."""
    model_dir = tmp_path / "models" / "m1"
    model_dir.mkdir(parents=True)
    (model_dir / "metrics.json").write_text(json.dumps({"val_rmse_mm": 0.1, "config": {}, "history": []}))
    script = f"""
import logging, sys, time
from pathlib import Path
from cell.fleet.mlflow_tracking import MlflowTracker
from core.cell_config import Tracking
logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
tracker = MlflowTracker(Tracking(uri="http://127.0.0.1:9"), "line-cell")
started = time.monotonic()
tracker.training_finished("led", Path({str(model_dir)!r}), 6)
tracker.switched_on("led", Path({str(model_dir)!r}), "final", "first model of the component", {{}})
print("calls", round(time.monotonic() - started, 3), tracker.registrations("led"), flush=True)
started = time.monotonic()
tracker.close(timeout_s=2.0)
print("close", round(time.monotonic() - started, 1), flush=True)
"""
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - started
    assert done.returncode == 0, done.stderr[-2000:]
    calls, close = done.stdout.splitlines()
    assert float(calls.split()[1]) < 0.05 and calls.endswith("[]"), calls
    assert 1.9 <= float(close.split()[1]) < 3.0, close
    warnings = [line for line in done.stderr.splitlines() if line.startswith("WARNING")]
    assert len(warnings) == 1 and "did not answer within 2 s" in warnings[0], done.stderr[-2000:]
    assert elapsed < 30, "the process ended without waiting for MLflow's retries"
