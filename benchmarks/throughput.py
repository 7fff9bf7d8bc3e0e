"""A board job's steady state, feeder to feeder: on a copy of a configured workspace (every component
servoing, nothing left to collect), `cell run JOB --boards W+N` under each cell given, and over the
last N boards per component the mean cycle and its time split on the cell clock, per board the mean
board time, with how many parts went in and how many at the first spiral point. The first W boards
are a warm-up, not counted: what a cell learns of its contact is the cell's own (`contact.json` names
the cell), so a workspace configured under another cell descends slowly until its probes have
measured the stack."""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cell.running.board_records import job_board_records, job_cycle_records
from cell.running.job_report import STEADY_PHASES, steady_cycles, steady_split
from core.workspace import EVENTS_FILE, JOBS_DIR, RUNS_DIR

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class ComponentFigures:
    component: str
    cycles: int
    inserted: int
    first_point: int
    servoed_steady: int  # servoed cycles that collected nothing: the ones the split is of
    mean_cycle_s: float | None
    phase_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ThroughputResult:
    cell: str
    warmup_boards: int
    boards: int
    mean_board_s: float | None
    per_component_s: float | None  # the mean board time over its components
    components: list[ComponentFigures]
    exit_code: int


def component_figures(name: str, records: list[dict[str, Any]]) -> ComponentFigures:
    steady = steady_cycles(records)
    phases, cycle = steady_split(steady) if steady else ({}, None)
    return ComponentFigures(
        component=name, cycles=len(records), inserted=sum(bool(r["success"]) for r in records),
        first_point=sum(bool(r.get("center_hit")) for r in records), servoed_steady=len(steady),
        mean_cycle_s=cycle, phase_s=phases,
    )


def board_times(run_dir: Path, warmup_boards: int) -> list[float]:
    """Each complete board's time on the cell clock after the warm-up."""
    return [float(board["time_s"]) for board in job_board_records(run_dir) if board["complete"] and board["board"] >= warmup_boards]


def run_throughput(job: Path, cell: Path, workspace: Path, boards: int, warmup_boards: int, seed: int) -> ThroughputResult:
    """The job on a copy of `workspace` (the workspace itself is left as it was)."""
    with tempfile.TemporaryDirectory(prefix="servocell-throughput-") as scratch:
        copy = Path(scratch) / "workspace"
        shutil.copytree(workspace, copy, ignore=shutil.ignore_patterns(JOBS_DIR))
        command = [sys.executable, "-m", "cell.cli.main", "run", str(job), "--cell", str(cell), "--workspace", str(copy),
                   "--boards", str(warmup_boards + boards), "--seed", str(seed), "--no-snapshots"]
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
        runs = sorted(copy.glob(f"{JOBS_DIR}/*/{RUNS_DIR}/*/{EVENTS_FILE}"))
        if not runs:
            raise RuntimeError(f"{' '.join(command)} wrote no job run: {done.stdout[-2000:]}{done.stderr[-2000:]}")
        run_dir = runs[-1].parent
        records = {name: [r for r in cycle_records if r["board"] >= warmup_boards]
                   for name, cycle_records in job_cycle_records(run_dir).items()}
        times = board_times(run_dir, warmup_boards)
    figures = [component_figures(name, cycle_records) for name, cycle_records in records.items()]
    mean_board = statistics.fmean(times) if times else None
    return ThroughputResult(str(cell), warmup_boards, len(times), mean_board, mean_board / len(figures) if mean_board and figures else None,
                            figures, done.returncode)


def table(result: ThroughputResult) -> str:
    """Markdown: one row per component, the mean servoed cycle and its split, then the board's mean."""
    def fmt(value: float | None) -> str:
        return "" if value is None else f"{value:.2f}"

    lines = ["| component | inserted | first point | steady cycles | " + " | ".join(STEADY_PHASES) + " | cycle (s) |",
             "|---|---:|---:|---:|" + "---:|" * (len(STEADY_PHASES) + 1)]
    for c in result.components:
        lines.append(f"| {c.component} | {c.inserted}/{c.cycles} | {c.first_point}/{c.cycles} | {c.servoed_steady} | "
                     + " | ".join(fmt(c.phase_s.get(phase)) for phase in STEADY_PHASES) + f" | {fmt(c.mean_cycle_s)} |")
    lines.append(f"| **board** ({result.boards} boards after {result.warmup_boards}) | | | | " + " | " * (len(STEADY_PHASES) - 1)
                 + f" | {fmt(result.mean_board_s)} ({fmt(result.per_component_s)} a component) |")
    return "\n".join(lines)
