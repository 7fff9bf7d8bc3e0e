"""A long board job in the simulator, watched from outside as a plant would watch it: the cell
process's memory, open files and threads, its trainings' memory and the workspace's disk use after
every board, and the slopes after a warm-up. Linux only (it reads /proc)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from core.retention import MB, directory_bytes
from core.workspace import EVENTS_FILE, JOBS_DIR, RUNS_DIR

ROOT = Path(__file__).resolve().parents[1]
POLL_S = 0.5


@dataclass(frozen=True)
class Sample:
    board: int
    wall_s: float
    rss_mb: float  # the cell process
    children_rss_mb: float  # its child processes (trainings, the viewer)
    open_files: int
    threads: int
    disk_mb: float  # the whole workspace


@dataclass(frozen=True)
class Slopes:
    warmup_boards: int
    rss_mb_per_100_boards: float
    open_files_per_100_boards: float
    threads_per_100_boards: float
    disk_mb_per_board: float


def _status_field(pid: int, name: str) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as stream:
        for line in stream:
            if line.startswith(name + ":"):
                return float(line.split()[1])
    return 0.0


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", encoding="ascii") as stream:
                fields = stream.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        if int(fields[1]) == pid:
            found.append(int(entry))
    return found


def process_sample(pid: int, board: int, wall_s: float, workspace: Path) -> Sample:
    children = _children(pid)
    children_kb = 0.0
    for child in children:
        try:
            children_kb += _status_field(child, "VmRSS")
        except OSError:
            continue
    return Sample(board, round(wall_s, 2), round(_status_field(pid, "VmRSS") / 1024, 2), round(children_kb / 1024, 2),
                  len(os.listdir(f"/proc/{pid}/fd")), int(_status_field(pid, "Threads")), round(directory_bytes(workspace) / MB, 2))


def slopes(samples: Sequence[Sample], warmup_boards: int) -> Slopes:
    """Least-squares slopes over the boards after `warmup_boards`."""
    after = [s for s in samples if s.board >= warmup_boards]
    if len(after) < 2:
        raise ValueError(f"{len(after)} boards after a warm-up of {warmup_boards}: no slope")
    boards = np.array([s.board for s in after], dtype=float)

    def slope(values: list[float]) -> float:
        return float(np.polyfit(boards, np.asarray(values, dtype=float), 1)[0])

    return Slopes(warmup_boards, round(100 * slope([s.rss_mb for s in after]), 3), round(100 * slope([s.open_files for s in after]), 3),
                  round(100 * slope([s.threads for s in after]), 3), round(slope([s.disk_mb for s in after]), 4))


def _finished_boards(workspace: Path) -> int:
    logs = sorted(workspace.glob(f"{JOBS_DIR}/*/{RUNS_DIR}/*/{EVENTS_FILE}"), key=lambda p: p.parent.name)
    if not logs:
        return 0
    with logs[-1].open(encoding="utf-8") as stream:
        return sum(1 for line in stream if '"event": "board_finished"' in line)


def run_soak(job: Path, boards: int, cell: Path, workspace: Path, seed: int, shifts: Sequence[str],
             on_board: Callable[[Sample], None] | None = None, extra: Sequence[str] = ()) -> tuple[list[Sample], int, str]:
    """`cell run JOB --boards N` with snapshots on, sampled after every board; returns the samples,
    the command's exit status and the tail of its output."""
    command = [sys.executable, "-m", "cell.cli.main", "run", str(job), "--cell", str(cell), "--workspace", str(workspace),
               "--boards", str(boards), "--seed", str(seed), *(arg for shift in shifts for arg in ("--shift", shift)), *extra]
    log = workspace.parent / "soak-output.txt"
    workspace.parent.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    samples: list[Sample] = []
    with log.open("w", encoding="utf-8") as output:
        process = subprocess.Popen(command, cwd=ROOT, stdout=output, stderr=subprocess.STDOUT, text=True)
        try:
            while process.poll() is None:
                done = _finished_boards(workspace)
                while len(samples) < done:
                    try:
                        sample = process_sample(process.pid, len(samples), time.monotonic() - started, workspace)
                    except OSError:
                        break  # the process ended between the poll and the read
                    samples.append(sample)
                    if on_board is not None:
                        on_board(sample)
                time.sleep(POLL_S)
        finally:
            if process.poll() is None:
                process.terminate()
                process.wait(timeout=30)
    return samples, process.returncode, log.read_text(encoding="utf-8")[-3000:]


def load_samples(path: Path) -> list[Sample]:
    """The samples a soak wrote as it went (`samples.jsonl`)."""
    return [Sample(**json.loads(line)) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def write_results(samples: Sequence[Sample], result: Slopes, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"samples": [asdict(s) for s in samples], "slopes": asdict(result)}, indent=1), encoding="utf-8")


def plot(samples: Sequence[Sample], warmup_boards: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    boards = [s.board for s in samples]
    figure, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    panels = [("cell process RSS (MB)", [s.rss_mb for s in samples]), ("trainings' RSS (MB)", [s.children_rss_mb for s in samples]),
              ("open files / threads", None), ("workspace on disk (MB)", [s.disk_mb for s in samples])]
    for axis, (title, values) in zip(axes.flat, panels, strict=True):
        if values is None:
            axis.plot(boards, [s.open_files for s in samples], label="open files")
            axis.plot(boards, [s.threads for s in samples], label="threads")
            axis.legend()
        else:
            axis.plot(boards, values)
        axis.axvline(warmup_boards, color="grey", linestyle=":")
        axis.set_title(title)
    for axis in axes[1]:
        axis.set_xlabel("board")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    plt.close(figure)
