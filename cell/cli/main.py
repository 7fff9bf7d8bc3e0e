"""The `cell` command: run, check, tree, view, calibrate, commission, snapshots, train, status, model-report;
evaluate (cell/cli/evaluate_command.py) and the benchmarks (benchmarks/cli.py)."""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import py_trees
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cell.cli.shared import (
    DEFAULT_CELL,
    DEFAULT_WORKSPACE,
    PAPER_RECIPES,
    CellOpt,
    RecipeArg,
    RecipeOrJobArg,
    app,
    configure_logging,
    console,
    fail,
    out,
    print_table,
    writer_of,
)
from core.errors import CellError
from core.workspace import DATASET_DIR, MODELS_DIR, REPORT_FILE, SUMMARY_FILE, ComponentDir

if TYPE_CHECKING:
    pass


@app.command()
def run(
    recipe: RecipeOrJobArg,
    cell: CellOpt = DEFAULT_CELL,
    insertions: Annotated[int, typer.Option(min=1, help="cell cycles to run")] = 10,
    boards: Annotated[int | None, typer.Option(min=1, help="a board job: boards in all (default: the job file's)")] = None,
    restart: Annotated[bool, typer.Option(help="a board job: start over instead of resuming an interrupted run")] = False,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    initial_error_mm: Annotated[float, typer.Option(min=0.0, help="extra in-plane approach error, uniform in a disc")] = 0.0,
    frames: Annotated[bool, typer.Option(help="save both camera frames after each insertion")] = False,
    snapshots: Annotated[bool, typer.Option(help="record a tree snapshot every tick")] = True,
    learning: Annotated[bool, typer.Option(help="collect data, train and servo (off: spiral search only)")] = True,
    shift: Annotated[list[str] | None, typer.Option(help="sim only: change the world unannounced, KIND@N (camera_moved, lighting, supplier_change; from grasp N on)")] = None,
    view: Annotated[bool, typer.Option("--view", help="serve the viewer on this run while it runs (see `cell view`)")] = False,
    view_host: Annotated[str, typer.Option(help="with --view: the address to serve on")] = "127.0.0.1",
    view_port: Annotated[int, typer.Option(min=0, max=65535, help="with --view: the port (0: any free one)")] = 8765,
    view_allow_host: Annotated[list[str] | None, typer.Option(help="with --view: answer requests that name this host too (see `cell view --allow-host`)")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Run N cell cycles of one component, or a board job's boards, and write RUN_DIR/summary.json."""
    configure_logging(verbose)
    from core.board_job import is_board_job

    if is_board_job(recipe):
        from cell.running.job_runner import JobOptions

        if view:
            fail(f"{recipe}: --view follows one component's run; for a board job run `cell view {workspace}` beside it")
        if frames:
            fail(f"{recipe}: --frames records one component's camera frames; run that component alone with `cell run RECIPE --frames`")

        _run_board_job(recipe, cell, workspace, JobOptions(boards, seed, initial_error_mm, record_snapshots=snapshots,
                                                           learning=learning, restart=restart, world_changes=tuple(shift or ())))
        return
    with writer_of(recipe, workspace, "run") as loaded_recipe:  # first: a second writer is refused at once
        from cell.running.runner import CycleRunner, RunInterrupted, RunOptions
        from core.cell_config import load_cell_config
        from core.workspace import Workspace

        try:
            loaded_cell = load_cell_config(cell)
            options = RunOptions(
                insertions, seed, initial_error_mm, record_snapshots=snapshots, record_frames=frames, learning=learning,
                world_changes=tuple(shift or ()),
            )
            progress = Progress(
                TextColumn(f"[bold]{loaded_recipe.name}[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                TextColumn("{task.fields[last]}"), console=console,
            )
            viewer = _start_viewer(workspace, view_host, view_port, loaded_recipe.name, tuple(view_allow_host or ())) if view else None
            with progress, ExitStack() as viewing:
                if viewer is not None:
                    viewing.callback(viewer)
                task = progress.add_task("cycles", total=insertions, last="")

                def on_cycle(record: dict[str, Any], failed_snapshot: str | None) -> None:
                    if failed_snapshot is not None:
                        progress.console.print(failed_snapshot, highlight=False, markup=False)
                    if record["success"]:
                        last = f"#{record['index']} inserted in {record['time_s']:.1f} s, {record['attempts']} attempts"
                    else:
                        last = f"#{record['index']} FAILED: {record['failure_reason']}"
                    progress.update(task, advance=1, last=last)

                runner = CycleRunner(loaded_recipe, recipe, loaded_cell, cell, Workspace(workspace), options, on_cycle)
                result = runner.run()
        except CellError as exc:
            fail(str(exc))
            return
        except RunInterrupted as exc:
            console.print(str(exc), highlight=False)
            raise typer.Exit(130) from None
        summary = json.loads((result.run_dir / SUMMARY_FILE).read_text())
        agg = summary["aggregate"]
        mean = f"{agg['mean_time_s']:.1f} s" if agg["mean_time_s"] is not None else "n/a"
        out.print(
            f"{loaded_recipe.name}: {agg['successes']}/{agg['insertions']} inserted, mean time {mean}, "
            f"{agg['center_hits']} at the first point; run directory {result.run_dir}",
            highlight=False,
        )
        from cell.running.configuration_cost import cost_lines

        for line in cost_lines(summary.get("configuration") or {}):
            out.print(line, highlight=False)


def _run_board_job(job_path: Path, cell: Path, workspace: Path, options: Any) -> None:
    from cell.running.board_records import job_cycle_records
    from cell.running.job_report import board_line, job_report
    from cell.running.job_runner import JobRunner
    from cell.running.runner import RunInterrupted
    from core.board_job import load_board_job
    from core.cell_config import load_cell_config
    from core.workspace import Workspace

    try:
        job, recipes = load_board_job(job_path)
        loaded_cell = load_cell_config(cell)
        progress = Progress(TextColumn(f"[bold]{job.name}[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                            TextColumn("{task.fields[last]}"), console=console)
        with progress:
            task = progress.add_task("boards", total=options.boards or job.boards, last="")

            def on_component(board: int, name: str, record: dict[str, Any]) -> None:
                state = f"{record['time_s']:.1f} s" if record["success"] else f"FAILED: {record['failure_reason']}"
                progress.update(task, last=f"board {board}: {name} {state}")

            def on_board(record: dict[str, Any]) -> None:
                progress.console.print(board_line(record), highlight=False)
                progress.update(task, completed=record["board"] + 1)

            result = JobRunner(job, job_path, recipes, loaded_cell, cell, Workspace(workspace), options, on_component, on_board).run()
    except CellError as exc:
        fail(str(exc))
        return
    except RunInterrupted as exc:
        console.print(f"{exc}; `cell run {job_path}` resumes the job", highlight=False)
        raise typer.Exit(130) from None
    out.print(job_report(json.loads((result.run_dir / SUMMARY_FILE).read_text()), job_cycle_records(result.run_dir)), highlight=False)


@app.command()
def check(
    recipes: Annotated[list[Path], typer.Argument(help="recipes or board jobs to validate", show_default=False)],
    cell: CellOpt = DEFAULT_CELL,
) -> None:
    """Validate recipes and the cell config (with its backend's own section); print each component's insertion tolerance."""
    from cell.running.backends import backend_settings, check_feasible, check_job_feasible
    from core.board_job import is_board_job, load_board_job
    from core.cell_config import load_cell_config
    from core.feasibility import search_reach_mm
    from core.recipe import load_recipe

    try:
        loaded_cell = load_cell_config(cell)
        backend_settings(loaded_cell, cell)
        jobs = [path for path in recipes if is_board_job(path)]
        loaded = {path: load_recipe(path) for path in recipes if path not in jobs}
        check_feasible(loaded_cell, cell, loaded)
        for job_path in jobs:
            job, job_recipes = load_board_job(job_path)
            check_job_feasible(job_path, job, job_recipes, loaded_cell, cell)
            out.print(f"{job_path}: ok (board job '{job.name}': {job.boards} boards of {len(job_recipes)} components, "
                      f"{', '.join(r.name for r in job_recipes.values())}; on a failure: {job.on_component_failure})",
                      highlight=False)
            loaded.update(job_recipes)
        out.print(f"{cell}: ok ({loaded_cell.backend_type} backend, {len(loaded_cell.cameras)} cameras)", highlight=False)
        for path, recipe in loaded.items():
            out.print(
                f"{path}: ok ({recipe.name}, {len(recipe.pins)} pins, insertion tolerance "
                f"{recipe.insertion_tolerance_mm:.3f} mm, spiral tolerance {recipe.spiral.tolerance_mm} mm, "
                f"search reach {search_reach_mm(recipe):g} mm)",
                highlight=False,
            )
    except CellError as exc:
        fail(str(exc))


@app.command()
def tree(recipe: RecipeOrJobArg, cell: CellOpt = DEFAULT_CELL) -> None:
    """Print the cell-cycle tree of a component, or a board job's tree (no robot needed)."""
    from behaviors.job_tree import JobComponent, build_job_tree
    from behaviors.tree import build_cycle_tree
    from core.board_job import is_board_job, load_board_job
    from core.cell_config import load_cell_config
    from core.geometry import MM
    from core.plan import plan_for
    from core.recipe import load_recipe

    try:
        loaded_cell = load_cell_config(cell)
        if is_board_job(recipe):
            job, recipes = load_board_job(recipe)
            job_cell = loaded_cell.model_copy(update={"board": job.board})
            components = [JobComponent(r, plan_for(r, job_cell)) for r in recipes.values()]
            root = build_job_tree(job.name, components, job_cell.safe_height_mm * MM, job.on_component_failure).root
        else:
            loaded_recipe = load_recipe(recipe)
            root = build_cycle_tree(loaded_recipe, plan_for(loaded_recipe, loaded_cell), loaded_cell.safe_height_mm * MM, learning=True)
    except CellError as exc:
        fail(str(exc))
        return
    out.print(py_trees.display.unicode_tree(root), highlight=False, markup=False)


def _print_pytrees_js(run_dir: Path, tick: int | None, failures: bool, cycle: int | None) -> None:
    from cell.viewer.pytrees_js import to_pytrees_js
    from cell.viewer.run_log import RunLog

    log = RunLog(run_dir)
    log.refresh()
    if log.structure is None:
        fail(f"{run_dir}: the snapshots hold no tree structure")
    assert log.structure is not None
    for index, compact in enumerate(log.ticks):
        if cycle is not None and compact["cycle"] != cycle:
            continue
        if tick is not None:
            selected = compact["tick"] == tick
        elif failures:
            selected = compact["root_status"] == "FAILURE"
        else:
            selected = compact["root_status"] != "RUNNING"
        if selected:
            out.print(json.dumps(to_pytrees_js(log.snapshot(index), log.structure)), highlight=False, markup=False, soft_wrap=True)


def _viewer_server(path: Path, host: str, port: int, live_component: str | None, allow_hosts: tuple[str, ...] = ()) -> Any:
    try:
        from cell.viewer.app import ViewerState
    except ImportError as exc:
        fail(f"the viewer needs starlette and uvicorn ({exc.name} is missing): pip install -e '.[view]'")
    from cell.viewer.server import LOCALHOST, ViewerServer
    from cell.viewer.workspace_index import ViewerInputError, ViewTarget, classify

    try:
        # a live run's workspace may hold nothing yet
        target = ViewTarget("workspace", path.resolve(), path.resolve()) if live_component else classify(path)
    except ViewerInputError as exc:
        fail(str(exc))
    server = ViewerServer(ViewerState(target, live_component), host, port, allow_hosts)
    try:
        server.bind()
    except OSError as exc:
        fail(f"viewer: {exc.strerror or exc}")
    if host not in (LOCALHOST, "localhost", "::1"):
        console.print(f"warning: the viewer listens on {host}: anyone who can reach it can read {target.root}", highlight=False)
    return server


def _start_viewer(workspace: Path, host: str, port: int, component: str, allow_hosts: tuple[str, ...] = ()) -> Any:
    """The viewer of a live run, in a child process; returns what stops it."""
    from cell.viewer.server import stop_child

    workspace.mkdir(parents=True, exist_ok=True)
    server = _viewer_server(workspace, host, port, component, allow_hosts)
    url = server.url
    child = server.spawn(workspace, component)
    console.print(f"viewer: {url} (follows this run)", highlight=False)
    return lambda: stop_child(child)


@app.command()
def view(
    path: Annotated[Path, typer.Argument(help="a run directory, a workspace or an evaluation directory", show_default=False)] = DEFAULT_WORKSPACE,
    host: Annotated[str, typer.Option(help="the address to serve on (another than 127.0.0.1 exposes the data)")] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=0, max=65535, help="the port (0: any free one)")] = 8765,
    allow_host: Annotated[list[str] | None, typer.Option(help="answer requests that name this host too (the address served and, on loopback, localhost are answered; '*': any, which lets other sites' pages read the data)")] = None,
    follow: Annotated[str | None, typer.Option(hidden=True, help="`cell run --view`: follow this component's new run")] = None,
    follow_since: Annotated[float | None, typer.Option(hidden=True, help="`cell run --view`: a run begun at or after this time")] = None,
    socket_fd: Annotated[int | None, typer.Option(hidden=True, help="`cell run --view`: serve on this inherited socket")] = None,
    parent_pid: Annotated[int | None, typer.Option(hidden=True, help="`cell run --view`: stop when this process is gone")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve a web page of a run (the tree over its ticks, the cameras' crops, the plots), a
    workspace (components, models, datasets, runs) or an evaluation (Fig. 7 and Table I)."""
    configure_logging(verbose)
    if socket_fd is not None:
        from cell.viewer.app import ViewerState
        from cell.viewer.server import ViewerServer
        from cell.viewer.workspace_index import ViewTarget

        workspace = path.resolve()
        child = ViewerServer(ViewerState(ViewTarget("workspace", workspace, workspace), follow, follow_since), host,
                             allow_hosts=tuple(allow_host or ()))
        child.adopt(socket_fd)
        child.serve_forever(parent_pid)
        return
    server = _viewer_server(path, host, port, None, tuple(allow_host or ()))
    if server.state.target.kind == "run":
        from cell.viewer.run_log import RunLog

        log = RunLog(server.state.target.start)
        log.refresh()
        torn = log.torn_tail()
        for warning in log.warnings + ([torn] if torn else []):
            console.print(f"warning: {warning}", highlight=False)
    out.print(f"viewer: {server.url}  (Ctrl-C to stop)", highlight=False)
    server.serve_forever()


@app.command()
def calibrate(
    cell: Annotated[Path, typer.Argument(help="the cell config whose cameras to calibrate", show_default=False)],
    board: Annotated[Path | None, typer.Option(help="the ChArUco board as printed (YAML: squares, square_mm, marker_mm, dictionary)")] = None,
    views: Annotated[int, typer.Option(min=3, max=60, help="board poses per camera")] = 24,
    search_mm: Annotated[float, typer.Option(min=1.0, max=50.0, help="how far from where the nominal calibration puts the board to look for it")] = 12.0,
    placed: Annotated[Path | None, typer.Option(help="the board lies in the cell instead, located by touching it with the TCP (YAML: origin_mm, x_edge_mm, y_edge_mm); poses only")] = None,
    output: Annotated[Path | None, typer.Option("--out", help="the calibrated cell config to write (default: CELL's name + .calibrated.yaml)")] = None,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Calibrate every camera (intrinsics and pose in the robot base frame) from a ChArUco board the
    arm holds, driven to poses the command chooses; write a cell config with the result."""
    configure_logging(verbose)
    import numpy as np

    from cell.commissioning.camera_calibration import (
        TouchedBoard,
        calibrate_placed,
        calibrated_cell_yaml,
        check_in_workspace,
        default_mount,
    )
    from cell.commissioning.camera_calibration import calibrate as run_calibration
    from cell.running.backends import create_backend
    from core.cell_config import load_cell_config
    from core.charuco import CharucoBoardSpec
    from core.config_loading import load_model
    from core.workspace import write_text_atomic

    try:
        loaded = load_cell_config(cell)
        spec = CharucoBoardSpec() if board is None else load_model(board, CharucoBoardSpec)
        touched = None if placed is None else load_model(placed, TouchedBoard)
        backend = create_backend(loaded, cell, {}, np.random.default_rng([seed, 0]))
        backend.connect()
        try:
            if touched is not None:
                results = calibrate_placed(backend, loaded, spec, touched, search_mm)
            else:
                results = run_calibration(backend, loaded, spec, default_mount(spec), views, check_target=check_in_workspace(loaded),
                                          progress=lambda i, n: console.print(f"view {i}/{n}", highlight=False) if verbose else None,
                                          search_mm=search_mm)
        finally:
            backend.disconnect()
    except CellError as exc:
        fail(str(exc))
        return
    target = output or cell.with_name(cell.stem + ".calibrated.yaml")
    for result in results:
        line = (f"{result.name}: {result.views} views, corner RMS {result.rms_px:.3f} px, fx {result.intrinsics.fx:.1f} "
                f"fy {result.intrinsics.fy:.1f} cx {result.intrinsics.cx:.1f} cy {result.intrinsics.cy:.1f} k1 {result.intrinsics.distortion[0]:.4f}; "
                f"the nominal hole moves {result.hole_shift_px:.1f} px; expected crop error {result.expected_crop_error_mm * 1000:.1f} um")
        if result.truth_error is not None:
            line += (f"; against the simulator's truth: {result.truth_error[0]:.3f} mm, {result.truth_error[1]:.4f} deg, "
                     f"the hole {result.truth_hole_px:.2f} px off (with the old calibration {result.nominal_truth_hole_px:.1f} px)")
        out.print(line, highlight=False)
    if target.exists():
        backup = target.with_name(target.name + ".bak")
        backup.write_bytes(target.read_bytes())
        out.print(f"the previous {target.name} is kept as {backup.name}", highlight=False)
    write_text_atomic(target, calibrated_cell_yaml(cell, results, loaded, target))
    out.print(f"wrote {target}: run with --cell {target}", highlight=False)


@app.command()
def commission(
    cell: Annotated[Path, typer.Argument(help="the cell config to commission", show_default=False)],
    recipes: Annotated[list[Path] | None, typer.Argument(help="the recipes it will run (default: the five shipped)", show_default=False)] = None,
    out_dir: Annotated[Path, typer.Option("--out", help="where the images to look at are written")] = Path("commissioning"),
    seed: Annotated[int, typer.Option(min=0)] = 0,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """A checked first run of a new cell: config, controller, gripper, camera frames, each recipe's
    hole in each camera's window (images to look at), the workspace drawn, and one dry cycle of
    each recipe at a quarter of the speed. Each step one line, OK or why not; exit 1 if any failed."""
    configure_logging(verbose)
    import numpy as np

    from cell.commissioning.commission import commission as run_commissioning
    from cell.running.backends import check_feasible, create_backend
    from core.cell_config import load_cell_config
    from core.recipe import load_recipe

    paths = recipes or PAPER_RECIPES
    try:
        loaded = load_cell_config(cell)
        loaded_recipes = {path: load_recipe(path) for path in paths}
        check_feasible(loaded, cell, loaded_recipes)
    except CellError as exc:
        fail(str(exc))
        return
    out.print(f"OK   config: {cell} and {len(loaded_recipes)} recipe(s) load and fit the cell", highlight=False)
    try:
        backend = create_backend(loaded, cell, loaded_recipes, np.random.default_rng([seed, 0]))
    except CellError as exc:
        fail(str(exc))
        return
    steps = run_commissioning(backend, loaded, cell, loaded_recipes, out_dir, seed,
                              lambda step: out.print(step.line(), highlight=False, markup=False))
    if not all(step.ok for step in steps):
        raise typer.Exit(1)


@app.command(name="snapshots")
def snapshots_command(
    run_dir: Annotated[Path, typer.Argument(help="a run directory (printed by `cell run`)", show_default=False)],
    tick: Annotated[int | None, typer.Option(help="show the tree at this tick")] = None,
    failures: Annotated[bool, typer.Option("--failures", help="show the tree at every failed cycle")] = False,
    cycle: Annotated[int | None, typer.Option(help="only ticks of this cycle")] = None,
    py_trees_js: Annotated[bool, typer.Option("--py-trees-js", help="print each selected tick as one line of py_trees_js's snapshot JSON")] = False,
) -> None:
    """Show recorded tree snapshots: one tick, every failure, or the last tick of each cycle."""
    from behaviors.snapshots import is_failure, load_snapshots, render_snapshot
    from core.retention import snapshot_file
    from core.workspace import SNAPSHOT_FILE

    if snapshot_file(run_dir) is None:
        fail(f"{run_dir}: no {SNAPSHOT_FILE} here (was the run started with --no-snapshots, or were its records dropped "
             "over the cell's records.budget_mb?)")
    if py_trees_js:
        _print_pytrees_js(run_dir, tick, failures, cycle)
        return
    shown = 0
    previous: dict[str, Any] | None = None
    try:
        for snapshot in load_snapshots(run_dir):
            if cycle is not None and snapshot["cycle"] != cycle:
                continue
            if tick is not None:
                selected = snapshot["tick"] == tick
            elif failures:
                selected = is_failure(snapshot)
            else:
                selected = snapshot["root_status"] != "RUNNING"
            if selected:
                out.print(render_snapshot(snapshot) + "\n", highlight=False, markup=False)
                shown += 1
            previous = snapshot
    except ValueError as exc:
        fail(str(exc))
    if shown == 0:
        what = f"tick {tick}" if tick is not None else ("failure" if failures else "finished cycle")
        last = f" (last recorded tick: {previous['tick']})" if previous else ""
        console.print(f"no {what} in {run_dir / SNAPSHOT_FILE}{last}", highlight=False)


@app.command()
def train(
    recipe: RecipeArg,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    max_minutes: Annotated[float | None, typer.Option(help="override the recipe's training time budget")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Train the servoing model from the collected data (no robot) and apply the servo gate."""
    configure_logging(verbose)
    with writer_of(recipe, workspace, "train") as loaded:  # before torch loads: a second writer is refused at once
        from cell.running.model_report import evaluate_checkpoint
        from core.dataset import Dataset, DatasetError
        from core.errors import ModelError
        from core.servo_state import ServoState, judge_training, training_config
        from core.training import CHECKPOINT, TrainingOutcome
        from core.workspace import Workspace, write_json_atomic
        from models.loading import load_for_recipe
        from models.train import train as run_training

        try:
            component_dir = Workspace(workspace).component_dir(loaded.name)
            dataset = Dataset(component_dir / DATASET_DIR)
            insertions = len(dataset.insertion_ids())
            state = ServoState.load(component_dir, loaded.collection.insertions)
            config = training_config(state, loaded, component_dir, insertions, whole_ensemble=True)
            if max_minutes is not None:
                config = config.adjusted(max_minutes=max_minutes)
            model_dir = component_dir / MODELS_DIR / f"{time.strftime('%Y%m%d-%H%M%S')}-n{insertions}"
            out.print(f"{loaded.name}: training {config.training.architecture} on {insertions} insertions -> {model_dir}", highlight=False)

            def report(entry: dict[str, Any]) -> None:
                out.print(
                    f"  epoch {entry['epoch']:3d}  train RMSE {entry['train_rmse_y'] * loaded.servo.crop_span_mm:.4f} mm  "
                    f"validation RMSE {entry['val_rmse_mm']:.4f} mm  ({entry['elapsed_s']:.0f} s)",
                    highlight=False,
                )
                out.file.flush()

            metadata = run_training(dataset.root, model_dir, config, report)
            outcome = TrainingOutcome(True, model_dir, metadata, f"validation RMSE {metadata['val_rmse_mm']:.4f} mm")
            decision = judge_training(state, component_dir, loaded, insertions, outcome, load_for_recipe)
            verdict = {
                "enabled": "servoing enabled",
                "more_data": f"needs more data (up to {state.required_insertions} insertions)",
                "provisional": f"servoing provisionally, needs more data for the final model (up to {state.required_insertions} insertions)",
                "kept": f"no better than the model in use, which stays (up to {state.required_insertions} insertions)",
            }.get(decision.outcome, f"refused: {decision.message}")
            out.print(
                f"{loaded.name}: validation RMSE {metadata['val_rmse_mm']:.4f} mm (threshold {loaded.training.rmse_threshold_mm} mm): {verdict}",
                highlight=False,
            )
            report_data = evaluate_checkpoint(component_dir, model_dir / CHECKPOINT, loaded)
            if report_data["rmse_vs_truth_mm"] is not None:
                out.print(
                    f"{loaded.name}: held-out RMSE of q against the simulator's truth {report_data['rmse_vs_truth_mm']:.4f} mm "
                    f"(label noise {report_data['label_noise_rmse_mm']:.4f} mm)",
                    highlight=False,
                )
            write_json_atomic(model_dir / REPORT_FILE, report_data)
        except (CellError, DatasetError, ModelError, ValueError) as exc:
            fail(str(exc))


@app.command()
def status(
    workspace: Annotated[Path, typer.Argument(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
) -> None:
    """Per component: data collected, model in use, validation error, drift monitor, servoing on/off;
    per board job: where its latest run stands."""
    from rich.table import Column, Table

    from cell.running.status import component_status, job_status
    from core.workspace import JOBS_DIR

    if not workspace.is_dir():
        fail(f"{workspace}: no such workspace")
    rows = [
        component_status(path) for path in sorted(workspace.iterdir())
        if path.name[:1].isalnum() and ComponentDir(path).has_data()
    ]
    if not rows:
        fail(f"{workspace}: no components here yet (run `cell run RECIPE --workspace {workspace}`)")
    table = Table(Column("component", no_wrap=True, min_width=max(len(row.name) for row in rows)),
                  "servoing", "data", "model", "registry", "val RMSE", "monitor", "last decision", "disk", "writing now")
    for row in rows:
        table.add_row(*row.cells())
    print_table(table)
    _print_prior(workspace)
    jobs_dir = workspace / JOBS_DIR
    jobs = [job_status(path) for path in sorted(jobs_dir.iterdir()) if path.is_dir()] if jobs_dir.is_dir() else []
    if jobs:
        job_table = Table(Column("board job", no_wrap=True, min_width=max(len(job.name) for job in jobs)),
                          Column("state", min_width=11), "boards", "board cycle time", "servoed (last board)", "latest run", "writing now")
        for job in jobs:
            job_table.add_row(*job.cells())
        print_table(job_table)


def _print_prior(workspace: Path) -> None:
    from core.dataset import DatasetError
    from core.prior import load_prior

    try:
        current = load_prior(workspace).current
    except DatasetError as exc:
        out.print(f"prior: {exc}", highlight=False)
        return
    if current is None:
        return
    loco = ", ".join(f"{s.component} {s.loco_rmse_mm:.3f} mm" for s in current.sources if s.loco_rmse_mm is not None)
    out.print(f"prior v{current.version} ({current.trained_at}): trained on "
              f"{', '.join(f'{s.component} ({s.insertions})' for s in current.sources)}"
              f"{'; each left out: ' + loco if loco else ''}", highlight=False)


@app.command(name="model-report")
def model_report(
    recipe: RecipeArg,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    checkpoint: Annotated[Path | None, typer.Option(help="a model.pt (default: the one in use)")] = None,
) -> None:
    """Accuracy of a model on its held-out insertions (against labels, and the sim's truth)."""
    from cell.running.model_report import evaluate_checkpoint
    from core.dataset import DatasetError
    from core.errors import ModelError
    from core.recipe import load_recipe
    from core.servo_state import ServoState
    from core.workspace import Workspace

    try:
        loaded = load_recipe(recipe)
        component_dir = Workspace(workspace).component_dir(loaded.name)
        if checkpoint is None:
            state = ServoState.load(component_dir, loaded.collection.insertions)
            if state.model is None:
                fail(f"{component_dir}: no model in use yet; pass --checkpoint")
                return
            checkpoint = component_dir / state.model
        out.print(json.dumps(evaluate_checkpoint(component_dir, checkpoint, loaded), indent=2), highlight=False)
    except (CellError, DatasetError, ModelError, ValueError) as exc:
        fail(str(exc))


@app.command(name="fit-time-model")
def fit_time_model_command(
    run_dir: Annotated[Path, typer.Argument(help="a run directory (on a real cell, or the loopback controller)", show_default=False)],
    cell: Annotated[Path, typer.Option("--cell", help="the simulated cell to fit (its motion limits, windows and cameras)")] = DEFAULT_CELL,
    out_file: Annotated[Path | None, typer.Option("--out", help="write the fitted profile here (a file a cell config can extend)")] = None,
) -> None:
    """Fit the simulated cell's latencies to a run's recorded servo timings."""
    import yaml

    from cell.running.backends import backend_settings
    from core.cell_config import load_cell_config
    from core.workspace import RunDir
    from sim.config import SimBackendConfig
    from sim.time_fit import fit_time_model

    summary_path = RunDir(run_dir).summary
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        loaded = load_cell_config(cell)
        settings = backend_settings(loaded, cell)
        if not isinstance(settings, SimBackendConfig):
            raise CellError(f"{cell}: backend.type: fit a simulated cell (type: sim), not '{loaded.backend_type}'")
        fit = fit_time_model(summary.get("records", []), loaded, settings.time_model)
    except OSError as exc:
        fail(f"{summary_path}: cannot read it ({exc.strerror or exc})")
        return
    except json.JSONDecodeError as exc:
        fail(f"{summary_path}: not valid JSON ({exc})")
        return
    except CellError as exc:
        fail(f"{summary_path}: {exc}")
        return
    profile = fit.as_profile(settings.time_model, run_dir.name)
    text = f"# fitted by `cell fit-time-model` to {fit.iterations} servo iterations of {run_dir}\n" + yaml.safe_dump(profile, sort_keys=False)
    out.print(text, highlight=False, markup=False)
    out.print(f"unexplained (rms): {json.dumps({k: round(v, 5) for k, v in fit.residuals.items()})}", highlight=False)
    if fit.kept:
        out.print(f"not in these records (the --cell profile's values kept): {', '.join(fit.kept)}; "
                  "record a run with servo.mode: stop_and_go to fit them", highlight=False)
    if out_file is not None:
        out_file.write_text(text, encoding="utf-8")
        console.print(f"written to {out_file}; a cell config uses it with `extends: [..., {out_file.name}]`", highlight=False)


# their commands join the app after these, in the order `cell --help` lists them
from cell.cli import evaluate_command, prior_command  # noqa: E402, F401


def main() -> None:  # pragma: no cover
    from core.backend_worker import left_behind

    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
    except SystemExit as exc:
        if left_behind():  # a vendor call never returned: exit without running its destructors
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        raise


if __name__ == "__main__":  # pragma: no cover
    main()
