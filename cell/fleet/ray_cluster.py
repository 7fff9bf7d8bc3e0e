"""Connecting to a Ray cluster (the `fleet` extra, imported only when a cell config names Ray).

The cell's code travels with every connection (Ray's `py_modules`): a worker needs torch (and for
evaluations SAPIEN), not a copy of this project, and never a file system shared with the cell."""

from __future__ import annotations

import importlib
import logging
import os
import socket
import sys
import threading
from collections.abc import Callable
from types import ModuleType
from typing import Any

from core.errors import CellError

logger = logging.getLogger(__name__)

TRAINING_CODE = ("core", "models")
EVALUATION_CODE = ("core", "models", "behaviors", "sim", "ur", "cell")


class ClusterUnavailable(CellError):
    """The cluster cannot be reached, or went away while a job ran on it."""


def import_ray(address: str | None = None) -> ModuleType:
    """Ray, told to stay on the loopback when the cluster is on this machine's (it would otherwise
    reach its own nodes through the machine's network address)."""
    endpoint = _host_port(address) if address else None
    if endpoint is not None and endpoint[0] in ("127.0.0.1", "localhost", "::1") and "ray" not in sys.modules:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        return importlib.import_module("ray")
    except ImportError:
        raise CellError("a Ray executor needs the fleet extra: pip install -e '.[fleet]'") from None


def _host_port(address: str) -> tuple[str, int] | None:
    """The TCP endpoint behind a Ray address ('host:port' or 'ray://host:port'); None for 'auto'."""
    bare = address.removeprefix("ray://")
    host, separator, port = bare.rpartition(":")
    if not separator or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_reachable(address: str, timeout_s: float) -> None:
    """Fail fast where the cluster's port does not answer (ray.init would wait without limit)."""
    endpoint = _host_port(address)
    if endpoint is None:
        return
    try:
        with socket.create_connection(endpoint, timeout=timeout_s):
            pass
    except OSError as exc:
        raise ClusterUnavailable(f"Ray cluster at {address} is unreachable ({exc})") from None


def watch_cluster(address: str, on_lost: Callable[[str], None], interval_s: float = 2.0, misses: int = 3) -> threading.Event:
    """Check the cluster's port every `interval_s` on a thread; after `misses` failed checks in a row,
    call `on_lost` with why (Ray itself notices a lost head only after a minute). Set the returned
    event to stop watching."""
    stopped = threading.Event()

    def watch() -> None:
        failed = 0
        while not stopped.wait(interval_s):
            try:
                check_reachable(address, interval_s)
                failed = 0
            except ClusterUnavailable as exc:
                failed += 1
                if failed >= misses:
                    on_lost(f"{exc}, {failed} checks {interval_s:.0f} s apart")
                    return

    threading.Thread(target=watch, name="ray-watch", daemon=True).start()
    return stopped


def connect(address: str, timeout_s: float, packages: tuple[str, ...], log_to_driver: bool = False) -> ModuleType:
    """ray.init against `address` with the named packages shipped to the workers; ClusterUnavailable
    when it is not reachable or does not answer within `timeout_s`."""
    ray = import_ray(address)
    check_reachable(address, timeout_s)
    modules = [importlib.import_module(name) for name in packages]
    outcome: dict[str, Any] = {}

    def init() -> None:
        try:
            ray.init(address=address, runtime_env={"py_modules": modules}, logging_level=logging.ERROR,
                     log_to_driver=log_to_driver, configure_logging=False)
            outcome["ok"] = True
        except Exception as exc:  # ray raises ConnectionError, RuntimeError, ValueError ... for a bad address
            outcome["error"] = exc

    thread = threading.Thread(target=init, name="ray-connect", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise ClusterUnavailable(f"Ray cluster at {address} did not accept a connection within {timeout_s:.0f} s")
    if "error" in outcome:
        error = outcome["error"]
        raise ClusterUnavailable(f"Ray cluster at {address}: {type(error).__name__}: {error}") from None
    return ray


def training_resources(ray: ModuleType, threads: int, gpus: str | int) -> dict[str, float]:
    """What one training asks the cluster for: a GPU where asked for (or, with 'auto', where the
    cluster has one), else its threads' CPUs, never more than the largest node offers (a request no
    node can meet would wait for ever)."""
    nodes = [node for node in ray.nodes() if node.get("Alive")]
    largest_cpus = max((node["Resources"].get("CPU", 0.0) for node in nodes), default=0.0)
    cluster_gpus = sum(node["Resources"].get("GPU", 0.0) for node in nodes)
    wanted_gpus = (1 if cluster_gpus >= 1 else 0) if gpus == "auto" else int(gpus)
    if wanted_gpus > 0:
        return {"num_gpus": float(wanted_gpus), "num_cpus": 1.0}
    if largest_cpus < 1:
        raise ClusterUnavailable("the Ray cluster has no node with a CPU for a training")
    return {"num_cpus": float(min(threads, largest_cpus))}
