"""`cell evaluate`: the paper's protocol (section IV) in one resumable run.

Per component: make sure a servoing model is in use (configuring it through the cell if not),
then run the same seeded trials four times: spiral search alone ("no_vs"), servoing then spiral
search as the recipe says ("vs"), the same with the recipe's other `servo.mode` ("vs_continuous" or
"vs_stop_and_go"), and the paper's Algorithm 1 on the same cell and model ("paper_vs": stop and go,
`servo.n_iters` iterations always, the cameras captured one after the other). Trial i meets the same world (board,
lighting, grasp) and the same sampled approach error in every mode: both come from (seed, i,
component) alone. Every finished trial is appended to
OUT/trials/<component>/<mode>.jsonl at once, so a rerun with the same OUT continues where it
stopped."""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from cell.evaluation.summary import configuration_report, summarize
from cell.running.runner import CycleRunner, RunOptions
from core.cell_config import CellConfig
from core.errors import CellError, ModelError
from core.plan import probe_policy
from core.probing import ContactKnowledge
from core.recipe import Recipe
from core.servo_state import FINAL, ServoState, wants_extension
from core.workspace import EVENTS_FILE, ComponentDir, Workspace, component_writer, write_json_atomic, write_text_atomic
from models.loading import load_for_recipe

logger = logging.getLogger(__name__)

CONTACT_PROBE_CYCLES = 2  # spiral-only cycles that teach a cell a component's contact before its trials

SERVOED_MODES = ("vs", "vs_continuous", "vs_stop_and_go", "paper_vs")
SERVO_MODE_OF = {"vs_continuous": "continuous", "vs_stop_and_go": "stop_and_go"}


def modes_for(recipe: Recipe) -> tuple[str, ...]:
    """Spiral search alone, the recipe's servoing as it is, its other `servo.mode`, and the paper's
    Algorithm 1."""
    other = "vs_continuous" if recipe.servo.mode == "stop_and_go" else "vs_stop_and_go"
    return ("no_vs", "vs", other, "paper_vs")
OPTIONS_FILE = "options.json"


@dataclass(frozen=True)
class EvaluationOptions:
    trials: int = 10
    error_radius_mm: float = 1.0
    seed: int = 0
    max_configuration_cycles: int = 200  # spiral cycles allowed while a new component configures itself
    record_snapshots: bool = True


class EvaluationProgress(Protocol):
    def stage(self, component: str, text: str) -> None: ...

    def trial(self, component: str, mode: str, record: dict[str, Any]) -> None: ...

    def resumed(self, component: str, mode: str, trials: int) -> None: ...


class EvaluationError(CellError):
    pass


@dataclass(frozen=True)
class TrialWork:
    """The trials of one mode still to run, as they are to run."""

    component: Component
    mode: str
    recipe: Recipe
    cell: CellConfig
    options: RunOptions
    records: list[dict[str, Any]]  # those already done (appended to as more finish)
    path: Path


class TrialExecutor(Protocol):
    """Runs modes' trials elsewhere (each on its own simulated cell) and hands back each mode's
    records, in trial order, as it finishes; raises CellError when it cannot go on."""

    def run(self, work: list[TrialWork], cell_path: Path, workspace: Workspace,
            finished: Callable[[TrialWork, list[dict[str, Any]]], None]) -> None: ...


@dataclass(frozen=True)
class Component:
    recipe: Recipe
    path: Path


@dataclass(frozen=True)
class Evaluation:
    components: list[Component]
    cell: CellConfig
    cell_path: Path
    workspace: Workspace
    out_dir: Path
    options: EvaluationOptions
    progress: EvaluationProgress | None = None
    executor: TrialExecutor | None = None  # None: every trial in this process, one after another

    def run(self) -> dict[str, Any]:
        self._check_options()
        with ExitStack() as writers:  # every component it will write, before the first cycle
            for component in self.components:
                writers.enter_context(component_writer(self.workspace.component_dir(component.recipe.name), "evaluate"))
            return self._run_all()

    def _run_all(self) -> dict[str, Any]:
        results: dict[str, Any] = {}
        if self.executor is not None:
            results = self._run_elsewhere(self.executor)
        else:
            for component in self.components:
                configuration = self._configure(component)
                self._probe_contact(component)
                trials = {mode: self._run_mode(component, mode) for mode in modes_for(component.recipe)}
                results[component.recipe.name] = {"configuration": configuration, "trials": trials,
                                                  "servo_mode": component.recipe.servo.mode}
        report = summarize(results, self.options, self.cell_path, [c.recipe.name for c in self.components], self.cell.profile,
                           self.cell.tolerances)
        write_json_atomic(self.out_dir / "evaluation.json", report)
        return report

    # -- options ---------------------------------------------------------------------------
    def _check_options(self) -> None:
        """A rerun continues only the evaluation it belongs to: same seed, error radius and cell."""
        wanted = {"seed": self.options.seed, "error_radius_mm": self.options.error_radius_mm, "cell": str(self.cell_path)}
        path = self.out_dir / OPTIONS_FILE
        if path.is_file():
            try:
                found = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise EvaluationError(f"{path}: unreadable ({exc}); use another --out") from None
            different = {key: found.get(key) for key, value in wanted.items() if found.get(key) != value}
            if different:
                raise EvaluationError(
                    f"{path}: this output directory belongs to an evaluation with {different}; "
                    "rerun with those options to continue it, or choose another --out"
                )
        write_json_atomic(path, wanted)

    # -- configuration ---------------------------------------------------------------------
    def _servo_ready(self, component: Component, extension_pending_ok: bool = False) -> bool:
        """A final model in use that loads; unless `extension_pending_ok`, with its ensemble complete."""
        recipe = component.recipe
        component_dir = self.workspace.component_dir(recipe.name)
        try:
            state = ServoState.load(component_dir, recipe.collection.insertions)
        except ValueError as exc:
            raise EvaluationError(str(exc)) from None
        if not state.enabled or state.model is None or state.stage != FINAL:
            return False
        if not extension_pending_ok and wants_extension(state, recipe):
            return False
        try:
            load_for_recipe(component_dir / state.model, recipe)
        except ModelError as exc:
            logger.warning("%s: the model in use cannot serve (%s); configuring again", recipe.name, exc)
            return False
        return True

    def _configure(self, component: Component) -> dict[str, Any]:
        recipe = component.recipe
        component_dir = self.workspace.component_dir(recipe.name)
        if self._servo_ready(component):
            self._stage(recipe.name, "servoing model in use; no configuration needed")
            return configuration_report(component_dir, configured_now=False, wall_s=None)
        self._stage(recipe.name, "configuring: spiral search, data collection and training through the cell")
        started = time.monotonic()
        options = RunOptions(
            insertions=self.options.max_configuration_cycles,
            seed=self.options.seed,
            initial_error_mm=0.0,
            record_snapshots=self.options.record_snapshots,
            learning=True,
            until_servo_enabled=True,
        )

        def on_cycle(record: dict[str, Any], _snapshot: str | None) -> None:
            collected = record.get("collected_insertion")
            what = f"collected insertion {collected}" if collected is not None else "spiral search"
            self._stage(recipe.name, f"configuring: cycle {record['index'] + 1}, {what}")

        CycleRunner(recipe, component.path, self.cell, self.cell_path, self.workspace, options, on_cycle).run()
        ready = self._servo_ready(component)
        if not ready and self._servo_ready(component, extension_pending_ok=True):
            logger.warning("%s: servoing is final, but its ensemble's further networks did not finish within %d cycles: "
                           "the trials use the final model in use", recipe.name, self.options.max_configuration_cycles)
        elif not ready:
            raise EvaluationError(
                f"{recipe.name}: servoing did not switch on within {self.options.max_configuration_cycles} cycles; "
                f"see {ComponentDir(component_dir).servo_state} and the run's {EVENTS_FILE}"
            )
        return configuration_report(component_dir, configured_now=True, wall_s=time.monotonic() - started)

    def _probe_contact(self, component: Component) -> None:
        if not contact_known(self.workspace, component.recipe, self.cell):
            self._stage(component.recipe.name, f"probing the contact in this cell: {CONTACT_PROBE_CYCLES} spiral-only cycles")
            probe_contact(component.recipe, component.path, self.cell, self.cell_path, self.workspace, self.options)

    # -- paired trials ---------------------------------------------------------------------
    def _trial_file(self, name: str, mode: str) -> Path:
        return self.out_dir / "trials" / name / f"{mode}.jsonl"

    def _load_trials(self, path: Path) -> list[dict[str, Any]]:
        records: list[dict[str, Any]] = []
        if not path.is_file():
            return records
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                logger.warning("%s: line %d is incomplete (an interrupted write); that trial runs again", path, number)
                break
            if record.get("index") != len(records):
                raise EvaluationError(f"{path}: line {number} holds trial {record.get('index')}, expected {len(records)}")
            records.append(record)
        return records[: self.options.trials]

    def _resume(self, component: Component, mode: str) -> tuple[list[dict[str, Any]], Path]:
        """The trials of `mode` already on disk (a torn last line dropped) and the file they are in."""
        name = component.recipe.name
        path = self._trial_file(name, mode)
        records = self._load_trials(path)
        _rewrite(path, records)  # drops a torn last line before appending
        if records and self.progress is not None:
            self.progress.resumed(name, mode, len(records))
        return records, path

    def _missing(self, component: Component, mode: str) -> tuple[list[dict[str, Any]], TrialWork | None]:
        """The trials of `mode` done so far, and what is left of them (None when all are done)."""
        records, path = self._resume(component, mode)
        missing = self.options.trials - len(records)
        name = component.recipe.name
        if missing <= 0:
            self._stage(name, f"{mode}: {len(records)} trials already done")
            return records, None
        self._stage(name, f"{mode}: trials {len(records) + 1}-{self.options.trials}")
        recipe, cell, options = mode_run(component.recipe, self.cell, mode, self.options, len(records), missing)
        return records, TrialWork(component, mode, recipe, cell, options, records, path)

    def _run_mode(self, component: Component, mode: str) -> list[dict[str, Any]]:
        records, work = self._missing(component, mode)
        if work is None:
            return records
        with work.path.open("a", encoding="utf-8") as stream:

            def on_cycle(record: dict[str, Any], _snapshot: str | None) -> None:
                self._append(stream, work, [record])

            CycleRunner(work.recipe, component.path, work.cell, self.cell_path, self.workspace, work.options, on_cycle).run()
        return work.records

    def _append(self, stream: IO[str], work: TrialWork, records: list[dict[str, Any]]) -> None:
        """Finished trials on disk at once (the file is what a rerun continues from), then counted."""
        stream.write("".join(json.dumps(record) + "\n" for record in records))
        stream.flush()
        os.fsync(stream.fileno())
        for record in records:
            work.records.append(record)
            if self.progress is not None:
                self.progress.trial(work.component.recipe.name, work.mode, record)

    def _run_elsewhere(self, executor: TrialExecutor) -> dict[str, Any]:
        """Every component configured here first (its training on the cell's own executor), then all
        their remaining trials at once on `executor`."""
        configurations = {c.recipe.name: self._configure(c) for c in self.components}
        for component in self.components:
            self._probe_contact(component)
        trials = {(c.recipe.name, mode): self._missing(c, mode) for c in self.components for mode in modes_for(c.recipe)}
        work = [left for _, left in trials.values() if left is not None]

        def finished(done: TrialWork, records: list[dict[str, Any]]) -> None:
            with done.path.open("a", encoding="utf-8") as stream:
                self._append(stream, done, records)

        executor.run(work, self.cell_path, self.workspace, finished)
        results: dict[str, Any] = {}
        for component in self.components:
            name = component.recipe.name
            results[name] = {"configuration": configurations[name],
                             "trials": {mode: trials[name, mode][0] for mode in modes_for(component.recipe)},
                             "servo_mode": component.recipe.servo.mode}
        return results

    def _stage(self, component: str, text: str) -> None:
        logger.debug("%s: %s", component, text)
        if self.progress is not None:
            self.progress.stage(component, text)


def contact_known(workspace: Workspace, recipe: Recipe, cell: CellConfig) -> bool:
    """Whether this cell has probed the component's contact (its `contact.json` there and this cell's)."""
    path = ComponentDir(workspace.component_dir(recipe.name)).contact
    try:
        return path.is_file() and ContactKnowledge(probe_policy(recipe, cell)).load(json.loads(path.read_text(encoding="utf-8")), cell.name)
    except (OSError, ValueError):
        return False


def probe_contact(recipe: Recipe, recipe_path: Path, cell: CellConfig, cell_path: Path, workspace: Workspace,
                  options: EvaluationOptions) -> None:
    """A few spiral-only cycles that teach this cell the component's contact, so that trials on models
    trained elsewhere (another profile, another world) start from what it learnt, as a cell's later runs
    do, instead of each descending through the stiffest contact's slow band."""
    run_options = RunOptions(insertions=CONTACT_PROBE_CYCLES, seed=options.seed, initial_error_mm=options.error_radius_mm,
                             record_snapshots=False, learning=False)
    CycleRunner(recipe, recipe_path, cell, cell_path, workspace, run_options).run()


def mode_run(
    recipe: Recipe, cell: CellConfig, mode: str, evaluation: EvaluationOptions, first: int, count: int,
) -> tuple[Recipe, CellConfig, RunOptions]:
    """The recipe, cell and run options of trials `first` to `first + count - 1` of one mode (the
    same wherever they run: each trial's world and approach come from the seed and its index)."""
    if mode == "paper_vs":
        recipe, cell = paper_algorithm(recipe, cell)
    if mode in SERVO_MODE_OF:
        recipe = recipe.model_copy(update={"servo": recipe.servo.model_copy(update={"mode": SERVO_MODE_OF[mode]})})
    options = RunOptions(
        insertions=count,
        seed=evaluation.seed,
        initial_error_mm=evaluation.error_radius_mm,
        record_snapshots=evaluation.record_snapshots,
        learning=mode in SERVOED_MODES,
        collect=False,
        replay_seeded_cycles=True,
        first_cycle=first,
    )
    return recipe, cell, options


def paper_algorithm(recipe: Recipe, cell: CellConfig) -> tuple[Recipe, CellConfig]:
    """The paper's Algorithm 1 on this cell: stop and go, every servo iteration taken, each camera
    captured after the last (the same model, crops, limits and spiral)."""
    servo = recipe.servo.model_copy(update={"stop_sigmas": None, "mode": "stop_and_go"})
    spiral = recipe.spiral.model_copy(update={"servoed_budget_sigmas": None})  # the whole spiral after servoing, as the paper
    return recipe.model_copy(update={"servo": servo, "spiral": spiral}), cell.model_copy(update={"camera_capture": "one_after_another"})


def _rewrite(path: Path, records: list[dict[str, Any]]) -> None:
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in records))
