"""`cell-bench`: the measurements behind the figures in docs/ (kills, servo latency, inference
runtimes, training, the sim clock's fit). Tooling beside the product: the product never imports it."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from cell.cli.shared import (
    DEFAULT_CELL,
    DEFAULT_WORKSPACE,
    CellOpt,
    RecipeArg,
    configure_logging,
    console,
    fail,
    out,
    writer_of,
)
from core.errors import CellError
from core.workspace import DATASET_DIR, ONNX_FILE

app = typer.Typer(add_completion=False, no_args_is_help=True, help="servocell's benchmarks: they write the figures in docs/.")


@app.command(name="kills")
def benchmark_kills(
    recipe: Annotated[Path, typer.Argument(help="a recipe (its learning is cut down so that every phase comes quickly)")] = Path("configs/components/led.yaml"),
    cell: CellOpt = DEFAULT_CELL,
    kills: Annotated[int, typer.Option(min=1, help="SIGKILLs, spread over the phases in turn")] = 200,
    workspace: Annotated[Path, typer.Option(help="a fresh workspace for the harness")] = Path("workspace-kills"),
    seed: Annotated[int, typer.Option(min=0)] = 0,
    report_file: Annotated[Path | None, typer.Option("--out", help="write the report (JSON) here")] = None,
) -> None:
    """Kill `cell run` at many moments (spiral, collection, dataset commit, training, servo.json
    update, summary rewrite, random) and check the workspace's invariants after each restart."""
    configure_logging(False)
    from benchmarks.kill_harness import quick_recipe, run_kill_harness

    if workspace.exists() and any(workspace.iterdir()):
        fail(f"{workspace}: not empty; the harness needs a fresh workspace")
    workspace.mkdir(parents=True, exist_ok=True)
    quick = quick_recipe(recipe, workspace / f"quick-{recipe.name}")
    started = time.monotonic()

    def progress(k: int, phase: str, seen: bool) -> None:
        console.print(f"kill {k + 1}/{kills}: {phase}{'' if seen else ' (not reached in time; killed anyway)'}", highlight=False)

    report = run_kill_harness(quick, cell, workspace, kills, seed, on_kill=progress).as_dict()
    report["wall_time_s"] = round(time.monotonic() - started, 1)
    if report_file is not None:
        report_file.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    out_text = f"{report['kills']} kills by phase {report['by_phase']}, not reached {report['phase_not_reached']}; "
    out_text += f"{len(report['violations'])} violations; final run {'ok' if report['final_run_ok'] else 'FAILED'}"
    out.print(out_text, highlight=False)
    for violation in report["violations"]:
        console.print(f"violation: {violation}", highlight=False, markup=False)
    if report["violations"] or not report["final_run_ok"]:
        raise typer.Exit(1)


@app.command(name="servo")
def benchmark_servo(
    recipe: RecipeArg,
    cell: CellOpt = DEFAULT_CELL,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    iterations: Annotated[int, typer.Option(min=1)] = 50,
) -> None:
    """Servo-iteration latency: render, crops, one batched forward pass for all cameras, solve."""
    from benchmarks.latency import servo_latency
    from core.cell_config import load_cell_config
    from core.errors import ModelError
    from core.recipe import load_recipe
    from core.servo_state import ServoState
    from core.workspace import Workspace
    from models.loading import load_for_recipe

    try:
        loaded, loaded_cell = load_recipe(recipe), load_cell_config(cell)
        component_dir = Workspace(workspace).component_dir(loaded.name)
        state = ServoState.load(component_dir, loaded.collection.insertions)
        model = load_for_recipe(component_dir / state.model, loaded) if state.model else None
        result = servo_latency(loaded, recipe, loaded_cell, cell, model, iterations)
    except (CellError, ModelError, ValueError) as exc:
        fail(str(exc))
        return
    out.print(json.dumps(result, indent=2), highlight=False)


@app.command(name="inference")
def benchmark_inference(
    recipe: RecipeArg,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    pairs: Annotated[int, typer.Option(min=2, help="batches of two crops (both cameras) to time")] = 100,
) -> None:
    """The component's model in torch against the same model exported to ONNX Runtime, on its own
    crops: latency and the largest difference in y (needs the onnx extra)."""
    from benchmarks.latency import inference_runtimes
    from core.dataset import CropParameters, Dataset, DatasetError
    from core.errors import ModelError
    from core.recipe import load_recipe
    from core.servo_state import ServoState
    from core.workspace import Workspace
    from models.loading import load_torch_for_recipe

    try:
        loaded = load_recipe(recipe)
        component_dir = Workspace(workspace).component_dir(loaded.name)
        state = ServoState.load(component_dir, loaded.collection.insertions)
        if not state.model:
            fail(f"{component_dir}: no model in use for {loaded.name}; configure it first (`cell run`)")
            return
        model = load_torch_for_recipe(component_dir / state.model, loaded)
        result = inference_runtimes(model, Dataset(component_dir / DATASET_DIR), CropParameters.of(loaded),
                                    component_dir / "benchmarks" / "inference" / ONNX_FILE, pairs)
    except (CellError, DatasetError, ModelError) as exc:
        fail(str(exc))
        return
    out.print(json.dumps(result, indent=2), highlight=False)


@app.command(name="training")
def benchmark_training_command(
    recipe: RecipeArg,
    workspace: Annotated[Path, typer.Option(help="where data, models and runs live")] = DEFAULT_WORKSPACE,
    option: Annotated[list[str] | None, typer.Option(help="an option by name (repeat; default: all)")] = None,
    warm_start_from: Annotated[list[Path] | None, typer.Option(help="instead: warm start from a model of these recipes' data (repeat)")] = None,
) -> None:
    """Held-out accuracy against training time for the training options, on the component's dataset
    (or, with --warm-start-from, from scratch against a warm start on fewer insertions)."""
    from benchmarks.training import OPTIONS, benchmark_training, benchmark_warm_start
    from core.dataset import DatasetError
    from core.errors import ModelError
    from core.recipe import load_recipe

    unknown = [name for name in option or [] if name not in OPTIONS]
    if unknown:
        fail(f"unknown option(s) {unknown}; known: {', '.join(OPTIONS)}")
    with writer_of(recipe, workspace, "benchmark-training") as loaded:
        from core.workspace import Workspace

        if warm_start_from:
            try:
                others = [load_recipe(path) for path in warm_start_from]
                rows = benchmark_warm_start(loaded, others, workspace, (option or ["smallcnn 64px 14ep"])[0], [3, 6],
                                            lambda row: out.print(json.dumps(row), highlight=False))
            except (CellError, DatasetError, ModelError) as exc:
                fail(str(exc))
                return
            path = Workspace(workspace).component_dir(loaded.name) / "benchmarks" / "warm-start" / "table.json"
            path.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
            out.print(f"written to {path}", highlight=False)
            return

        def report(row: dict[str, Any]) -> None:
            truth = "-" if row["rmse_vs_truth_mm"] is None else f"{row['rmse_vs_truth_mm']:.4f}"
            near = row["rmse_vs_truth_within_0.3mm_mm"]
            near_text = "-" if near is None else f"{near:.4f}"
            out.print(f"| {row['option']} | {row['epochs']} | {row['train_s']:.0f} | {row['s_per_epoch']:.1f} | "
                      f"{row['val_rmse_vs_labels_mm']:.4f} | {truth} | {near_text} |", highlight=False)

        out.print("| option | epochs | training (s) | s/epoch | held-out RMSE vs labels (mm) | vs sim truth (mm) | "
                  "vs sim truth within 0.3 mm (mm) |\n|---|---:|---:|---:|---:|---:|---:|", highlight=False)
        try:
            rows = benchmark_training(loaded, Workspace(workspace).component_dir(loaded.name), option or list(OPTIONS), report)
        except (CellError, DatasetError, ModelError) as exc:
            fail(str(exc))
            return
        path = Workspace(workspace).component_dir(loaded.name) / "benchmarks" / "training" / "table.json"
        path.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
        out.print(f"written to {path}", highlight=False)


def _seed_list(seeds: str, example_range: str) -> list[int]:
    """`--seeds` as a range (1-5) or a list (1,3); a bad one fails, naming the option."""
    try:
        if "-" in seeds:
            low, high = (int(part) for part in seeds.split("-", 1))
            return list(range(low, high + 1))
        return [int(part) for part in seeds.split(",")]
    except ValueError:
        fail(f"--seeds {seeds!r}: give a range ({example_range}) or a list (1,3)")


TABLE_BEGIN = "<!-- configuration table: generated by `cell-bench configuration`; do not edit -->"
TABLE_END = "<!-- end of the configuration table -->"


@app.command(name="configuration")
def configuration_command(
    recipes: Annotated[list[Path] | None, typer.Argument(help="recipes (default: every one in configs/components/)")] = None,
    seeds: Annotated[str, typer.Option(help="seeds, e.g. 1-5 or 1,3")] = "1-5",
    cell: CellOpt = DEFAULT_CELL,
    root: Annotated[Path, typer.Option(help="workspaces and per-run results (kept: a second call goes on where one stopped)")] = Path("benchmark-configuration"),
    doc: Annotated[Path | None, typer.Option(help="write the table into this markdown file, between its markers")] = None,
) -> None:
    """From empty workspaces: the README's 40-cycle run per component and seed, then 10 cycles on what
    it learnt; the times to provisional and final servoing, the models' errors, median and worst seed."""
    configure_logging(False)
    from benchmarks.configuration import ConfigurationResult, run_benchmark, table

    chosen = recipes or sorted(Path("configs/components").glob("*.yaml"))
    seed_list = _seed_list(seeds, "1-5")

    def progress(result: ConfigurationResult) -> None:
        final = "never" if result.final_s is None else f"{result.final_s:.0f} s"
        console.print(f"{result.component} seed {result.seed}: final {final}, {result.trainings} trainings", highlight=False)

    rows = table(run_benchmark(chosen, seed_list, cell, root, progress))
    out.print(rows, highlight=False, markup=False)
    if doc is not None:
        _write_between_markers(doc, doc.read_text(encoding="utf-8"), TABLE_BEGIN, TABLE_END, rows)
        console.print(f"written to {doc}", highlight=False)


PRIOR_BEGIN = "<!-- prior table: generated by `cell-bench prior`; do not edit -->"
PRIOR_END = "<!-- end of the prior table -->"


@app.command(name="prior")
def prior_command(
    recipes: Annotated[list[Path], typer.Argument(help="the components to leave out, one at a time")],
    source: Annotated[list[str], typer.Option(help="COMPONENT=WORKSPACE: where a component's data is (repeatable)")],
    seeds: Annotated[str, typer.Option(help="seeds, e.g. 1-3 or 1,3")] = "1-3",
    cell: CellOpt = DEFAULT_CELL,
    root: Annotated[Path, typer.Option(help="workspaces and per-run results (kept: a second call goes on where one stopped)")] = Path("benchmark-prior"),
    baseline: Annotated[list[Path] | None, typer.Option(help="a `cell-bench configuration` root with the same components and seeds (repeatable)")] = None,
    doc: Annotated[Path | None, typer.Option(help="write the table into this markdown file, between its markers")] = None,
) -> None:
    """Leave one component out: the prior on the others' data, then the component's 40-cycle run from its
    empty directory, beside the same run without a prior (`cell-bench configuration`'s)."""
    configure_logging(False)
    from benchmarks.prior import PriorResult, run_benchmark, stored_results, summary, table

    sources: dict[str, Path] = {}
    for item in source:
        component, _, path = item.partition("=")
        if not path or not (Path(path) / component / DATASET_DIR).is_dir():
            fail(f"--source {item!r}: give COMPONENT=WORKSPACE, a workspace with COMPONENT/{DATASET_DIR}/")
            return
        sources[component] = Path(path)
    seed_list = _seed_list(seeds, "1-3")

    def progress(result: PriorResult) -> None:
        console.print(f"{result.component} seed {result.seed}: first servoed cycle {result.cycles.first_servoed_cycle}, "
                      f"first 10 cycles {result.cycles.insertion_s_first_10:.2f} s", highlight=False)

    run_benchmark(recipes, seed_list, sources, cell, root, baseline or [], progress)
    results = stored_results(root)  # with those of earlier calls into the same root
    rows = table(results) + "\n\n" + summary(results)
    out.print(rows, highlight=False, markup=False)
    if doc is not None:
        _write_between_markers(doc, doc.read_text(encoding="utf-8"), PRIOR_BEGIN, PRIOR_END, rows)
        console.print(f"written to {doc}", highlight=False)


@app.command(name="soak")
def soak_command(
    job: Annotated[Path, typer.Argument(help="a board job")] = Path("configs/boards/five-components.yaml"),
    boards: Annotated[int, typer.Option(min=2, help="boards to run")] = 200,
    cell: CellOpt = DEFAULT_CELL,
    root: Annotated[Path, typer.Option(help="the soak's workspace goes in ROOT/ws (emptied first), its samples in ROOT/soak.json")] = Path("benchmark-soak"),
    seed: Annotated[int, typer.Option(min=0)] = 0,
    shift: Annotated[list[str] | None, typer.Option(help="world changes on the way, KIND@N (`cell run --shift`)")] = None,
    warmup: Annotated[float, typer.Option(min=0.0, max=0.9, help="the share of the boards before the slopes are taken")] = 0.2,
    doc: Annotated[Path | None, typer.Option(help="write the figure beside this markdown file and the table into it, between its markers")] = None,
    from_samples: Annotated[bool, typer.Option("--from-samples", help="run nothing: the slopes, table and figure of ROOT/samples.jsonl (a soak cut short)")] = False,
    learning: Annotated[bool, typer.Option("--learning/--no-learning", help="--no-learning: spiral search only (the cell's own bookkeeping, no model)")] = True,
) -> None:
    """A long board job with snapshots on, sampled after every board: the cell's memory, open files,
    threads, its trainings' memory, the workspace's disk; the slopes after the warm-up."""
    import shutil

    configure_logging(False)
    from benchmarks.soak import load_samples, run_soak

    workspace = root / "ws"
    progress = root / "samples.jsonl"  # each board's sample as it comes: a soak cut short still has them
    if from_samples:
        if not progress.is_file():
            fail(f"{progress}: no samples (run the soak first)")
        _write_soak(load_samples(progress), warmup, root, doc, f"cut short after {len(load_samples(progress))} of {boards} boards")
        return
    shutil.rmtree(workspace, ignore_errors=True)
    progress.parent.mkdir(parents=True, exist_ok=True)
    progress.write_text("", encoding="utf-8")

    def on_board(sample: Any) -> None:
        with progress.open("a", encoding="utf-8") as stream:
            stream.write(json.dumps(sample.__dict__) + "\n")
        console.print(f"board {sample.board}: {sample.rss_mb:.0f} MB, {sample.open_files} files, {sample.threads} threads, "
                      f"disk {sample.disk_mb:.0f} MB", highlight=False)

    samples, code, output = run_soak(job, boards, cell, workspace, seed, shift or [], on_board, extra=[] if learning else ["--no-learning"])
    if code != 0:
        fail(f"the soak's `cell run` exited {code} after {len(samples)} boards:\n{output}")
    _write_soak(samples, warmup, root, doc, None)


def _write_soak(samples: list[Any], warmup: float, root: Path, doc: Path | None, note: str | None) -> None:
    from benchmarks.soak import plot, slopes, write_results

    warmup_boards = int(warmup * len(samples))
    try:
        result = slopes(samples, warmup_boards)
    except ValueError as exc:
        fail(str(exc))
        return
    write_results(samples, result, root / "soak.json")
    out.print(json.dumps({"boards": len(samples), "wall_s": samples[-1].wall_s, "slopes": result.__dict__}, indent=1), highlight=False)
    if doc is not None:
        figure = doc.parent / (doc.stem + ".png")
        plot(samples, warmup_boards, figure)
        rows = "\n".join(f"| {s.board} | {s.wall_s:.0f} | {s.rss_mb:.0f} | {s.children_rss_mb:.0f} | {s.open_files} | {s.threads} | {s.disk_mb:.0f} |"
                         for s in samples if s.board % max(len(samples) // 20, 1) == 0 or s is samples[-1])
        table = (f"![soak]({figure.name})\n\n{'' if note is None else f'The soak was {note}.' + chr(10) + chr(10)}"
                 f"| board | wall (s) | cell RSS (MB) | trainings' RSS (MB) | open files | threads | disk (MB) |\n"
                 f"|---:|---:|---:|---:|---:|---:|---:|\n{rows}\n\nAfter the first {warmup_boards} boards: RSS "
                 f"{result.rss_mb_per_100_boards:+.2f} MB, open files {result.open_files_per_100_boards:+.2f}, threads "
                 f"{result.threads_per_100_boards:+.2f} per 100 boards; disk {result.disk_mb_per_board:+.3f} MB per board.")
        text = doc.read_text(encoding="utf-8") if doc.exists() else f"# Soak\n\n{SOAK_BEGIN}\n{SOAK_END}\n"
        _write_between_markers(doc, text, SOAK_BEGIN, SOAK_END, table)
        console.print(f"written to {doc}", highlight=False)


SOAK_BEGIN = "<!-- soak table: generated by `cell-bench soak`; do not edit -->"
SOAK_END = "<!-- end of the soak table -->"


PROBE_BEGIN = "<!-- probing table: generated by `cell-bench probe`; do not edit -->"
PROBE_END = "<!-- end of the probing table -->"


@app.command(name="probe")
def probe_command(
    recipes: Annotated[list[Path] | None, typer.Argument(help="recipes (default: the five shipped)")] = None,
    cell: CellOpt = DEFAULT_CELL,
    stiffness: Annotated[list[float] | None, typer.Option(help="contact stack stiffness, N/mm (repeat)")] = None,
    cycles: Annotated[int, typer.Option(min=1, help="spiral-only cycles per component and stiffness")] = 3,
    seed: Annotated[int, typer.Option(min=0)] = 1,
    initial_error_mm: Annotated[float, typer.Option(min=0.0)] = 1.0,
    root: Annotated[Path, typer.Option(help="workspaces and cells go here")] = Path("benchmark-probe"),
    checkout: Annotated[Path | None, typer.Option(help="run another checkout's `cell run` (an earlier commit, to compare)")] = None,
    fast_all_the_way: Annotated[bool, typer.Option("--fast-all-the-way", help="probe.slow_near_contact false: the approach speed all the way down")] = False,
    doc: Annotated[Path | None, typer.Option(help="write the table into this markdown file, between its markers")] = None,
) -> None:
    """Spiral-only cycles against contact stacks of each stiffness: cell-clock time per spiral
    attempt (compute not charged: motion and probing alone) and each attempt's peak force."""
    configure_logging(False)
    from benchmarks.probing import ROOT as PROJECT
    from benchmarks.probing import measure

    chosen = recipes or [Path("configs/components") / f"{name}.yaml" for name in ("ph", "led", "c1", "dsub", "c2")]
    rows = []
    for recipe in chosen:
        for k in stiffness or [20.0, 200.0, 1000.0]:
            row = measure(recipe, cell, k, cycles, seed, initial_error_mm, root.resolve(), (checkout or PROJECT).resolve(),
                          slow_near_contact=not fast_all_the_way)
            rows.append(row)
            console.print(row, highlight=False)
    lines = ["| component | stiffness (N/mm) | inserted | attempts | s per attempt | peak force median / max (N) | stopped |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        peaks = "-" if row.max_peak_n is None else f"{row.median_peak_n} / {row.max_peak_n}"
        per = "-" if row.s_per_attempt is None else f"{row.s_per_attempt:.3f}"
        lines.append(f"| {row.component} | {row.stiffness_n_per_mm:g} | {row.inserted}/{row.cycles} | {row.attempts} | {per} | {peaks} | "
                     f"{row.stopped or ''} |")
    table = "\n".join(lines)
    out.print(table, highlight=False, markup=False)
    if doc is not None:
        _write_between_markers(doc, doc.read_text(encoding="utf-8"), PROBE_BEGIN, PROBE_END, table)


REFINEMENT_BEGIN = "<!-- refinement table: generated by `cell-bench refinement`; do not edit -->"
REFINEMENT_END = "<!-- end of the refinement table -->"


@app.command(name="refinement")
def refinement_command(
    recipes: Annotated[list[Path] | None, typer.Argument(help="recipes (default: the five shipped)")] = None,
    cell: CellOpt = DEFAULT_CELL,
    insertions: Annotated[int, typer.Option(min=1, help="insertions per component, each in a fresh cell (seeds 0, 1, ...)")] = 40,
    steps: Annotated[int | None, typer.Option(min=1, help="instead of the recipe's collection.refine_steps")] = None,
    first_steps: Annotated[int | None, typer.Option(min=0, help="instead of the recipe's collection.refine_first_steps")] = None,
    checkout: Annotated[Path | None, typer.Option(help="measure another checkout's leaf (an earlier commit, to compare)")] = None,
    label: Annotated[str | None, typer.Option(help="the row's name in the table (default: the setting)")] = None,
    doc: Annotated[Path | None, typer.Option(help="add the rows to the table in this markdown file, between its markers")] = None,
) -> None:
    """The centre refinement after a spiral success: its label origin against the simulator's true centre
    (RMS, 90th percentile, worst), its probes and its cell-clock time per insertion."""
    configure_logging(False)
    from benchmarks.refinement import ROOT as PROJECT
    from benchmarks.refinement import measure

    chosen = recipes or [Path("configs/components") / f"{name}.yaml" for name in ("ph", "led", "c1", "dsub", "c2")]
    lines = []
    for recipe in chosen:
        row = measure(recipe, cell, insertions, steps, first_steps, (checkout or PROJECT).resolve())
        console.print(row, highlight=False)
        lines.append(f"| {row.component} | {label or row.setting} | {row.insertions} | {row.rms_mm:.4f} | {row.p90_mm:.4f} | "
                     f"{row.worst_mm:.4f} | {row.probes:.1f} | {row.cell_s:.2f} |")
    header = ["| component | refinement | insertions | origin vs truth, RMS (mm) | 90 % (mm) | worst (mm) | probes | cell time (s) |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    out.print("\n".join(header + lines), highlight=False, markup=False)
    if doc is not None:
        text = doc.read_text(encoding="utf-8")
        kept: list[str] = []
        if REFINEMENT_BEGIN in text:
            kept = [line for line in text.split(REFINEMENT_BEGIN)[1].split(REFINEMENT_END)[0].strip().splitlines()[2:] if line]
        _write_between_markers(doc, text, REFINEMENT_BEGIN, REFINEMENT_END, "\n".join(header + kept + lines))


@app.command(name="render")
def render_command(
    recipe: RecipeArg = Path("configs/components/led.yaml"),
    cell: CellOpt = DEFAULT_CELL,
    pairs: Annotated[int, typer.Option(min=1, help="frame pairs timed per variant")] = 30,
) -> None:
    """What a frame pair of the crop windows costs the simulator, each part of the cell's picture
    (shadows, depth of field, distortion, board print) alone and all of it, sensor noise included."""
    configure_logging(False)
    from benchmarks.render import measure_render_costs

    try:
        costs = measure_render_costs(recipe, cell, pairs)
    except CellError as exc:
        fail(str(exc))
        return
    out.print("| picture | ms a pair | window |\n|---|---|---|", highlight=False, markup=False)
    for cost in costs:
        out.print(f"| {cost.variant} | {cost.ms_per_pair:.0f} | {cost.window_px[0]} x {cost.window_px[1]} px |", highlight=False, markup=False)


@app.command(name="throughput")
def throughput_command(
    job: Annotated[Path, typer.Argument(help="a board job")] = Path("configs/boards/five-components.yaml"),
    cells: Annotated[list[Path] | None, typer.Option("--cell", help="cell configs, each run in turn (default: the paper and the modern profile)")] = None,
    workspace: Annotated[Path, typer.Option(help="a workspace where every component of the job servoes (copied, not changed)")] = DEFAULT_WORKSPACE,
    boards: Annotated[int, typer.Option(min=1, help="boards counted")] = 10,
    warmup: Annotated[int, typer.Option(min=0, help="boards run first and not counted (the cell learning its contact)")] = 2,
    seed: Annotated[int, typer.Option(min=0)] = 0,
) -> None:
    """A board job's steady state, feeder to feeder: per component the mean servoed cycle and its time
    split on the cell clock, per board its mean, under each cell (on a copy of the workspace)."""
    configure_logging(False)
    from benchmarks.throughput import run_throughput, table

    for cell in cells or [Path("configs/cells/sim.yaml"), Path("configs/cells/sim-modern.yaml")]:
        try:
            result = run_throughput(job, cell, workspace, boards, warmup, seed)
        except (CellError, RuntimeError, OSError) as exc:
            fail(f"{cell}: {exc}")
            return
        out.print(f"\n{cell} (exit {result.exit_code}):\n" + table(result), highlight=False, markup=False)


def _write_between_markers(doc: Path, text: str, begin: str, end: str, table: str) -> None:
    """`text` (the document as it is) with `table` between its markers, written to `doc`."""
    if begin not in text or end not in text:
        fail(f"{doc}: no table markers; add {begin!r} and {end!r} where the table goes")
    before, rest = text.split(begin, 1)
    doc.write_text(f"{before}{begin}\n{table}\n{end}{rest.split(end, 1)[1]}", encoding="utf-8")


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
