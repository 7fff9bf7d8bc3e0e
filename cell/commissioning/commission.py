"""A checked first run of a cell (`cell commission`): each step one line, OK or why not, and the
images a person should look at (each recipe's hole in each camera's window, the workspace)."""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.backend import CellBackend, KnowsCameraClocks, PixelWindow
from core.cameras import project
from core.cell_config import CameraConfig, CellConfig
from core.crops import crop_corners, servo_views
from core.errors import CellError
from core.geometry import MM
from core.plan import plan_for
from core.recipe import Recipe

logger = logging.getLogger(__name__)

DRY_RUN_SPEED_SCALE = 0.25
MIN_IMAGE_STD = 2.0  # grey levels: below this a frame is blank (lens cap, no light)


@dataclass(frozen=True)
class Step:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'OK  ' if self.ok else 'FAIL'} {self.name}: {self.detail}"


def check_gripper(backend: CellBackend) -> Step:
    backend.gripper_open()
    holding = backend.gripper_close()
    backend.gripper_open()
    if holding:
        return Step("gripper", False, "closed on something with nothing to grip: is a part left in the fingers?")
    return Step("gripper", True, "opens and closes (empty, as it should be)")


def check_frames(backend: CellBackend, cell: CellConfig) -> Step:
    """A full frame from every camera, at the calibrated size and not blank; two in a row, whose
    stamps keep their order and come before their receipt; what each camera says of its exposure and
    of its own clock."""
    windows = {c.name: PixelWindow(0, 0, c.intrinsics.width, c.intrinsics.height) for c in cell.cameras}
    first = backend.capture(windows)
    frames = backend.capture(windows)
    problems = []
    for name, later in frames.items():
        earlier = first.get(name)
        if earlier is not None and not earlier.timestamp_s < later.timestamp_s:
            problems.append(f"{name}'s second frame is stamped {later.timestamp_s - earlier.timestamp_s:+.4f} s after its first")
        if later.received_s is not None and later.timestamp_s > later.received_s:
            problems.append(f"{name}'s frame is stamped {later.timestamp_s - later.received_s:.4f} s after it was received")
    for camera in cell.cameras:
        frame = frames.get(camera.name)
        if frame is None:
            problems.append(f"{camera.name} delivered no frame")
            continue
        height, width = frame.image.shape[:2]
        if (width, height) != (camera.intrinsics.width, camera.intrinsics.height):
            problems.append(f"{camera.name} delivers {width} x {height}, the config says {camera.intrinsics.width} x {camera.intrinsics.height}")
        elif float(frame.image.std()) < MIN_IMAGE_STD:
            problems.append(f"{camera.name}'s frame is blank (lens cap? light?)")
    if problems:
        return Step("cameras", False, "; ".join(problems))
    clocks = backend.camera_clock_uncertainty_s() if isinstance(backend, KnowsCameraClocks) else {}

    def described(camera: CameraConfig) -> str:
        frame, clock = frames[camera.name], clocks.get(camera.name)
        said = [f"exposure {frame.exposure_s * 1e3:.2f} ms"] if frame.exposure_s > 0 else ["no exposure time"]
        if clock is not None:
            said.append(f"its clock known to +-{clock * 1e3:.1f} ms")
        return f"{camera.name} {camera.intrinsics.width} x {camera.intrinsics.height} ({', '.join(said)})"

    return Step("cameras", True, ", ".join(described(c) for c in cell.cameras))


def hole_images(backend: CellBackend, cell: CellConfig, recipes: Sequence[Recipe], out_dir: Path) -> Step:
    """Each recipe's servo window in each camera, with the nominal insertion point and the crop
    drawn, written for a person to look at (whether the real hole is there only a look tells:
    the windows are cut around where the calibration says it is); FAIL where a window is blank."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written, problems = [], []
    for recipe in recipes:
        plan = plan_for(recipe, cell)
        views = servo_views(cell, recipe, plan)
        frames = backend.capture(views.windows)
        for name, frame in frames.items():
            camera = views.cameras[name]
            image = cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)
            offset = np.array([frame.window.x0, frame.window.y0], dtype=float)
            (u, v), depth = project(camera, views.centre)  # the hole the crops look at (`servo.crop_pin`'s, or the origin's)
            centre = np.array([u, v]) - offset
            marked = recipe.pins[recipe.servo.crop_pin or 0]
            radius = max(3, round(marked.hole_diameter_mm * MM * camera.intrinsics.fx / depth / 2))
            corners = [project(camera, c)[0] - offset for c in crop_corners(camera, views.centre, views.crops[name])]
            outline = np.array([corners[0], corners[1], corners[3], corners[2]], dtype=np.int32)
            cv2.polylines(image, [outline], True, (0, 200, 255), 1)
            cv2.circle(image, (round(centre[0]), round(centre[1])), int(radius), (0, 0, 255), 1)
            path = out_dir / f"{recipe.name}-{name}.png"
            cv2.imwrite(str(path), image)
            written.append(path.name)
            if float(frame.image.std()) < MIN_IMAGE_STD:
                problems.append(f"{recipe.name}: {name}'s window is blank")
    if problems:
        return Step("holes in view", False, "; ".join(problems) + f" (look at {out_dir})")
    return Step("holes in view", True, f"{len(written)} windows written to {out_dir} with the nominal insertion point (red) and the crop (orange): look whether the hole is there")


def workspace_drawing(cell: CellConfig, recipes: Sequence[Recipe], path: Path) -> Step:
    """The workspace box, the robot's reach, the board, each hole, feeder and the reject position,
    and the cameras, seen from above and from the side."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    figure = Figure(figsize=(11, 5), dpi=100)
    top, side = figure.subplots(1, 2)
    box_min, box_max = np.asarray(cell.workspace.min_mm), np.asarray(cell.workspace.max_mm)
    base = np.asarray(cell.workspace.robot_base_mm)
    for axis, (i, j), title in ((top, (0, 1), "from above (x, y)"), (side, (0, 2), "from the side (x, z)")):
        axis.add_patch(Rectangle((box_min[i], box_min[j]), box_max[i] - box_min[i], box_max[j] - box_min[j],
                                 fill=False, ls="--", color="tab:blue", label="workspace box"))
        axis.add_patch(Circle((base[i], base[j]), cell.workspace.reach_mm, fill=False, color="tab:gray", ls=":", label="reach"))
        axis.plot(base[i], base[j], "k^", label="robot base")
        board = np.asarray(cell.board.position_mm)
        size = cell.board.size_mm
        axis.add_patch(Rectangle((board[i] - size[0] / 2, board[j] - (size[1] / 2 if j == 1 else size[2])),
                                 size[0], size[1] if j == 1 else size[2], color="tab:green", alpha=0.4, label="PCB"))
        for recipe in recipes:
            plan = plan_for(recipe, cell)
            hole, pick = plan.hole / MM, plan.feeder_pick.position / MM
            axis.plot(hole[i], hole[j], "r+")
            axis.plot(pick[i], pick[j], "s", color="tab:orange")
            axis.annotate(recipe.name, (pick[i], pick[j]), fontsize=7)
        if j == 2:
            safe = cell.board.position_mm[2] + cell.safe_height_mm
            axis.axhline(safe, color="tab:red", lw=0.8, ls="-.", label="safe plane (below it only near a hole or feeder)")
        reject = np.asarray(cell.reject_position_mm)
        axis.plot(reject[i], reject[j], "x", color="tab:red", label="reject")
        for camera in cell.cameras:
            position = camera.extrinsics.cell_from_camera().position / MM
            axis.plot(position[i], position[j], "o", color="tab:purple")
            axis.annotate(camera.name, (position[i], position[j]), fontsize=7)
        axis.set_title(title)
        axis.set_aspect("equal")
        axis.set_xlim(min(box_min[i], base[i]) - 60, box_max[i] + 60)
        axis.set_ylim(min(box_min[j], base[j], *(c.extrinsics.position_mm[j] for c in cell.cameras)) - 60, box_max[j] + 60)
        axis.grid(True, alpha=0.3)
    top.legend(fontsize=7, loc="upper left")
    side.legend(fontsize=7, loc="upper left")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return Step("workspace", True, f"drawn in {path} (box, reach, safe plane, PCB, holes +, feeders squares, reject x, cameras): look at it")


def dry_run(cell: CellConfig, cell_path: Path, recipes: dict[Path, Recipe], seed: int) -> list[Step]:
    """One cycle of each recipe at a quarter of the configured speeds, spiral search only, in a
    scratch workspace (the cell's own data is not touched)."""
    from cell.running.runner import CycleRunner, RunOptions
    from core.workspace import Workspace

    motion = cell.motion
    slow = cell.model_copy(update={"motion": motion.model_copy(update={
        "speed_mm_s": motion.speed_mm_s * DRY_RUN_SPEED_SCALE, "fine_speed_mm_s": motion.fine_speed_mm_s * DRY_RUN_SPEED_SCALE,
    })})
    steps = []
    with tempfile.TemporaryDirectory(prefix="commission-") as scratch:
        for path, recipe in recipes.items():
            options = RunOptions(insertions=1, seed=seed, learning=False, record_snapshots=False)
            result = CycleRunner(recipe, path, slow, cell_path, Workspace(Path(scratch)), options).run()
            [record] = result.records
            if record["success"]:
                steps.append(Step(f"dry run {recipe.name}", True, f"inserted at {DRY_RUN_SPEED_SCALE:g} x speed, {record['attempts']} attempts, "
                                  f"cycle {record['cycle_time_s']:.1f} s"))
            else:
                steps.append(Step(f"dry run {recipe.name}", False, f"{record['outcome']}: {record['failure_reason']}"))
    return steps


def commission(
    backend: CellBackend, cell: CellConfig, cell_path: Path, recipes: dict[Path, Recipe], out_dir: Path, seed: int,
    report: Callable[[Step], None],
) -> list[Step]:
    steps: list[Step] = []

    def record(step: Step) -> None:
        steps.append(step)
        report(step)

    try:
        backend.connect()
    except CellError as exc:
        record(Step("controller", False, str(exc)))
        return steps
    record(Step("controller", True, f"{cell.backend_type} backend connected"))
    try:
        for check in (lambda: check_gripper(backend), lambda: check_frames(backend, cell),
                      lambda: hole_images(backend, cell, list(recipes.values()), out_dir)):
            try:
                record(check())
            except CellError as exc:
                record(Step("check", False, str(exc)))
    finally:
        backend.disconnect()
    record(workspace_drawing(cell, list(recipes.values()), out_dir / "workspace.png"))
    if all(step.ok for step in steps):
        for step in dry_run(cell, cell_path, recipes, seed):
            record(step)
    else:
        record(Step("dry run", False, "not run: fix the steps above first"))
    return steps
