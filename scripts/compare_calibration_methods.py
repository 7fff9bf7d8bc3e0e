"""The three ways to a camera's pose from views of a board the arm holds, on the same views in the
simulator, against its true cameras: Zhang's planar intrinsics then PnP through the known mount,
hand-eye (cv2.calibrateRobotWorldHandEye), and the joint fit `cell calibrate` uses.

    .venv/bin/python scripts/compare_calibration_methods.py [--cell configs/cells/sim.yaml] [--views 24]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cell.commissioning import camera_calibration as cc  # noqa: E402
from cell.running.backends import create_backend  # noqa: E402
from core.cell_config import load_cell_config  # noqa: E402
from core.charuco import CharucoBoardSpec  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cell", type=Path, default=ROOT / "configs" / "cells" / "sim.yaml")
    parser.add_argument("--views", type=int, default=24)
    args = parser.parse_args()
    cell = load_cell_config(args.cell)
    backend = create_backend(cell, args.cell, {}, np.random.default_rng([0, 0]))
    backend.connect()
    spec = CharucoBoardSpec()
    mount = cc.default_mount(spec)
    views = cc.collect_views(backend, cell, spec, mount, args.views)
    truth = backend.true_camera_poses()  # type: ignore[attr-defined]

    def show(label: str, pose: object) -> None:
        mm, deg = cc.pose_error(pose, truth[camera.name])  # type: ignore[arg-type]
        print(f"  {label:<44} {mm:.3f} mm {deg:.4f} deg")

    for camera in cell.cameras:
        print(camera.name, "nominal:", "{:.3f} mm {:.4f} deg".format(*cc.pose_error(camera.extrinsics.cell_from_camera(), truth[camera.name])))
        planar = cc.fit_intrinsics(camera, views)
        show(f"planar intrinsics (fx {planar.intrinsics.fx:.1f}) + PnP via mount", cc.extrinsics_direct(camera.name, planar.intrinsics, views, mount)[0])
        pose, found_mount = cc.extrinsics_hand_eye(camera.name, planar.intrinsics, views)
        show("planar intrinsics + hand-eye", pose)
        print(f"  {'  (hand-eye mount error)':<44} {cc.pose_error(found_mount, mount)[0]:.3f} mm {cc.pose_error(found_mount, mount)[1]:.4f} deg")
        show("true intrinsics + PnP via mount", cc.extrinsics_direct(camera.name, camera.intrinsics, views, mount)[0])
        for model in ("k1", "none", "k1k2p"):
            fit, pose = cc.fit_joint(camera, views, mount, model)
            show(f"joint fit, distortion {model} (fx {fit.intrinsics.fx:.1f})", pose)


if __name__ == "__main__":
    main()
