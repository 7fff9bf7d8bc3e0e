"""`cell evaluate`: the paper's protocol, here or on a Ray cluster."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cell.cli.shared import (
    DEFAULT_CELL,
    DEFAULT_WORKSPACE,
    PAPER_RECIPES,
    CellOpt,
    app,
    configure_logging,
    console,
    fail,
    out,
)
from core.errors import CellError

if TYPE_CHECKING:
    from cell.evaluation.trials import TrialExecutor
    from core.cell_config import CellConfig


class _EvaluationProgress:
    def __init__(self, progress: Progress, task: Any) -> None:
        self._progress, self._task = progress, task

    def stage(self, component: str, text: str) -> None:
        self._progress.update(self._task, last=f"{component}: {text}")

    def trial(self, component: str, mode: str, record: dict[str, Any]) -> None:
        outcome = f"{record['time_s']:.2f} s, {record['attempts']} attempts" if record["success"] else f"FAILED: {record['failure_reason']}"
        line = f"{component} {mode} trial {record['index'] + 1}: {outcome}"
        self._progress.console.print(line, highlight=False, markup=False)
        self._progress.update(self._task, advance=1, last=line)

    def resumed(self, component: str, mode: str, trials: int) -> None:
        self._progress.update(self._task, advance=trials, last=f"{component} {mode}: {trials} trials from an earlier run")


def _trial_executor(name: str, address: str | None, cell: CellConfig, cell_path: Path) -> TrialExecutor | None:
    if name == "local":
        return None
    ray = cell.trainer.ray
    address = address or (ray.address if ray is not None else None)
    if address is None:
        fail(f"--executor ray needs --ray-address, or trainer.ray.address in {cell_path}")
    from cell.fleet.ray_cluster import check_reachable
    from cell.fleet.ray_evaluation import RayTrialExecutor

    timeout_s = ray.connect_timeout_s if ray is not None else 30.0
    check_reachable(str(address), timeout_s)  # before any component is configured
    return RayTrialExecutor(str(address), timeout_s)


@app.command()
def evaluate(
    recipes: Annotated[list[Path] | None, typer.Argument(help="recipes, or one board job (default: PH, LED, C1, DSUB, C2)", show_default=False)] = None,
    cell: CellOpt = DEFAULT_CELL,
    trials: Annotated[int, typer.Option(min=1, help="trials per component and mode")] = 10,
    error_radius_mm: Annotated[float, typer.Option(min=0.0, help="sampled in-plane approach error, uniform in a disc")] = 1.0,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    out_dir: Annotated[Path, typer.Option("--out", help="where the evaluation is written (rerun to continue it)")] = Path("evaluation"),
    snapshots: Annotated[bool, typer.Option(help="record a tree snapshot every tick")] = True,
    executor: Annotated[str, typer.Option(help="local: every trial here, one after another; ray: each mode's trials "
                                          "as a task on a Ray cluster, in parallel (the fleet extra)")] = "local",
    ray_address: Annotated[str | None, typer.Option(help="the cluster (default: the cell config's trainer.ray.address)")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """The paper's protocol: each component with and without servoing on the same sampled errors.

    Configures a component through the cell first when it has no servoing model; writes
    OUT/evaluation.json, OUT/evaluation.md (Table I) and OUT/error_vs_time.png (Fig. 7)."""
    if executor not in ("local", "ray"):
        fail(f"--executor {executor}: choose local or ray")
    configure_logging(verbose)
    from cell.evaluation.report import write_reports
    from cell.evaluation.trials import Component, Evaluation, EvaluationOptions, modes_for
    from cell.running.runner import RunInterrupted
    from core.board_job import is_board_job, load_board_job
    from core.cell_config import load_cell_config
    from core.recipe import load_recipe
    from core.workspace import Workspace

    paths = recipes or PAPER_RECIPES
    try:
        loaded_cell = load_cell_config(cell)
        jobs = [path for path in paths if is_board_job(path)]
        if jobs and len(paths) > 1:
            fail(f"{jobs[0]}: a board job is evaluated on its own (its components on its board); give it alone")
        if jobs:
            job, job_recipes = load_board_job(jobs[0])
            loaded_cell = loaded_cell.model_copy(update={"board": job.board})
            paths = list(job_recipes)
        components = [Component(load_recipe(path), path) for path in paths]
        names = [c.recipe.name for c in components]
        if len(set(names)) != len(names):
            fail(f"the same component was given twice: {', '.join(names)}")
        out_dir.mkdir(parents=True, exist_ok=True)
        options = EvaluationOptions(trials=trials, error_radius_mm=error_radius_mm, seed=seed, record_snapshots=snapshots)
        progress = Progress(
            TextColumn("[bold]evaluate[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TextColumn("{task.fields[last]}"), console=console,
        )
        elsewhere = _trial_executor(executor, ray_address, loaded_cell, cell)
        with progress:
            task = progress.add_task("trials", total=sum(len(modes_for(c.recipe)) for c in components) * trials, last="")
            evaluation = Evaluation(components, loaded_cell, cell, Workspace(workspace), out_dir, options,
                                    _EvaluationProgress(progress, task), elsewhere)
            report = evaluation.run()
        write_reports(report, out_dir)
    except CellError as exc:
        fail(str(exc))
        return
    except RunInterrupted as exc:
        console.print(f"{exc}; rerun the same command to continue the evaluation in {out_dir}", highlight=False)
        raise typer.Exit(130) from None
    overall = report["overall"]
    vs, no_vs = overall["vs"], overall["no_vs"]
    out.print((out_dir / "evaluation.md").read_text(encoding="utf-8"), highlight=False, markup=False)
    out.print(
        f"vs: {vs['successes']}/{vs['insertions']} inserted, {vs['center_hits']} at the first point, mean "
        f"{vs['mean_time_s'] or float('nan'):.2f} s; no vs: {no_vs['successes']}/{no_vs['insertions']}, mean "
        f"{no_vs['mean_time_s'] or float('nan'):.2f} s; ratio {overall['ratio_no_vs_to_vs'] or float('nan'):.1f}; "
        f"written to {out_dir}",
        highlight=False,
    )
    if not overall["pairs_identical"]:
        console.print(f"[bold red]warning:[/] some trials differ between the modes: see pair_mismatches in {out_dir / 'evaluation.json'}")
