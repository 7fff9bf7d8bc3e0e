"""What the supervised driver process costs: the same calls through ur_rtde in-process (driver:
thread) and in the child (driver: process), against the loopback controller.
Run: python -m tests.bench_ur_driver"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from core.cell_config import load_cell_config
from core.geometry import MM
from tests.loopback import LoopbackController
from tests.loopback.world import world_for
from ur.arm import URArm
from ur.config import URBackendConfig
from ur.driver import ArmProcess

ROOT = Path(__file__).resolve().parents[1]


def measure(arm: URArm | ArmProcess, calls: int, moves: int) -> dict[str, float]:
    arm.connect()
    try:
        pose_times = []
        for _ in range(calls):
            started = time.perf_counter()
            arm.tcp_pose()
            pose_times.append(time.perf_counter() - started)
        move_times = []
        start = arm.tcp_pose()
        for k in range(moves):
            target = start.with_position(start.position + np.array([0.0, 0.0, (0.5 if k % 2 == 0 else 0.0) * MM]))
            started = time.perf_counter()
            arm.move_linear(target, 0.05, 0.8)
            move_times.append(time.perf_counter() - started)
        return {"tcp_pose_median_ms": statistics.median(pose_times) * 1e3,
                "tcp_pose_p95_ms": float(np.percentile(pose_times, 95)) * 1e3,
                "move_0.5mm_median_ms": statistics.median(move_times) * 1e3}
    finally:
        arm.disconnect()


def main() -> int:
    cell_path = ROOT / "configs" / "cells" / "ur.yaml"
    data = yaml.safe_load(cell_path.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        data["backend"]["robot"]["host"] = "127.79.0.1"
        for camera in data["cameras"]:
            data["backend"]["cameras"][camera["name"]] = {"source": str(Path(tmp) / "none-*.png")}
        path = Path(tmp) / "ur.yaml"
        path.write_text(yaml.safe_dump(data))
        settings = URBackendConfig.model_validate(load_cell_config(path).backend)
        world = world_for(ROOT / "configs" / "components" / "led.yaml", path, time_scale=1.0)
        with LoopbackController("127.79.0.1", world):
            for name, arm in (("thread", URArm(settings.robot)), ("process", ArmProcess(settings.robot))):
                print(name, {k: round(v, 3) for k, v in measure(arm, calls=500, moves=20).items()}, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
