"""`cell evaluate` of the five components on this machine, in this process's order (local) and as
Ray tasks on a cluster of `--workers` worker nodes on the loopback (one CPU each), on copies of one
configured workspace; the wall time of each, measured, and whether their trials agree.

    .venv/bin/python scripts/benchmark_fleet.py --workspace W --trials 4 --workers 2 --out benchmark-fleet

W must hold a servoing model for every component (the benchmark times trials, not configuration).
Writes OUT/fleet_benchmark.json. Run nothing else meanwhile: the machine's cores are what is measured."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COMPONENTS = [str(ROOT / "configs" / "components" / f"{name}.yaml") for name in ("ph", "led", "c1", "dsub", "c2")]
SAME_EVERYWHERE = ("index", "success", "outcome", "attempts", "servo_used", "center_hit", "true_initial_error_mm")


def start_cluster(workers: int) -> tuple[subprocess.Popen[str], str]:
    process = subprocess.Popen([sys.executable, "-m", "cell.fleet.local_cluster", "--workers", str(workers), "--worker-cpus", "1"],
                               stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith("address="):
            return process, line.strip().removeprefix("address=")
    raise SystemExit(f"the local cluster did not start (exit {process.wait()})")


def evaluate(workspace: Path, out: Path, cell: str, trials: int, extra: list[str]) -> float:
    command = [sys.executable, "-m", "cell.cli.main", "evaluate", *COMPONENTS, "--cell", cell, "--trials", str(trials),
               "--workspace", str(workspace), "--out", str(out), *extra]
    started = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    wall = time.monotonic() - started
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return wall


def trials_of(out: Path) -> dict[str, list[dict[str, Any]]]:
    return {f"{path.parent.name}/{path.stem}": [json.loads(line) for line in path.read_text().splitlines()]
            for path in sorted((out / "trials").glob("*/*.jsonl"))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--cell", default=str(ROOT / "configs" / "cells" / "sim.yaml"))
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmark-fleet"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"trials": args.trials, "cell": args.cell, "cores": os.cpu_count(), "workers": args.workers}
    for executor in ("local", "ray"):
        workspace = args.out / f"workspace-{executor}"
        shutil.rmtree(workspace, ignore_errors=True)
        shutil.copytree(args.workspace, workspace, ignore=shutil.ignore_patterns("runs", "benchmarks"))
        shutil.rmtree(args.out / f"evaluation-{executor}", ignore_errors=True)
        cluster = None
        extra = ["--no-snapshots"]
        if executor == "ray":
            started = time.monotonic()
            cluster, address = start_cluster(args.workers)
            results["cluster_start_s"] = round(time.monotonic() - started, 1)
            extra += ["--executor", "ray", "--ray-address", address]
        try:
            results[f"{executor}_wall_s"] = round(evaluate(workspace, args.out / f"evaluation-{executor}", args.cell, args.trials, extra), 1)
        finally:
            if cluster is not None:
                os.killpg(cluster.pid, signal.SIGTERM)
                cluster.wait(timeout=60)
        print(f"{executor}: {results[f'{executor}_wall_s']} s", flush=True)
    local, ray = trials_of(args.out / "evaluation-local"), trials_of(args.out / "evaluation-ray")
    results["modes"] = len(local)
    results["same_outcomes"] = all([{k: r[k] for k in SAME_EVERYWHERE} for r in local[m]] == [{k: r[k] for k in SAME_EVERYWHERE} for r in ray[m]]
                                   for m in local) and local.keys() == ray.keys()
    pairs = [(a["time_s"], b["time_s"]) for m in local for a, b in zip(local[m], ray[m], strict=True)]
    results["mean_abs_time_difference_s"] = round(sum(abs(a - b) for a, b in pairs) / len(pairs), 4)
    results["speed_up"] = round(results["local_wall_s"] / results["ray_wall_s"], 2)
    (args.out / "fleet_benchmark.json").write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
