"""What probing costs and what force it builds against fixtures of different stiffness: spiral-only
cycles of each component (`cell run --no-learning`) in a cell whose contact stack is set to each
stiffness, the cell-clock time per spiral attempt and each attempt's peak force from the records."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from core.workspace import RUNS_DIR, SUMMARY_FILE

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class ProbeRow:
    component: str
    stiffness_n_per_mm: float
    cycles: int
    inserted: int
    attempts: int
    s_per_attempt: float | None  # spiral search time over its attempts, inserted cycles
    median_peak_n: float | None
    max_peak_n: float | None
    stopped: str | None  # the run's fault, if it stopped


def _cell_with_stiffness(cell: Path, stiffness_n_per_mm: float, path: Path, slow_near_contact: bool = True) -> Path:
    shipped = (yaml.safe_load(cell.read_text(encoding="utf-8")).get("backend") or {}).get("board_recipes") or []
    data: dict[str, Any] = {"extends": str(cell.resolve()), "backend": {"contact": {"stiffness_n_per_mm": stiffness_n_per_mm},
                                                        "time_model": {"charge_compute_time": False},
                                                        "board_recipes": [str((cell.parent / p).resolve()) for p in shipped]}}
    if not slow_near_contact:
        data["probe"] = {"slow_near_contact": False}
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def measure(recipe: Path, cell: Path, stiffness_n_per_mm: float, cycles: int, seed: int, initial_error_mm: float, root: Path,
            checkout: Path = ROOT, slow_near_contact: bool = True) -> ProbeRow:
    """`cell run` from `checkout` (another commit's working tree, to compare) into an empty workspace."""
    name = recipe.stem
    where = root / f"{name}-{stiffness_n_per_mm:g}"
    where.mkdir(parents=True, exist_ok=True)
    cell_path = _cell_with_stiffness(cell, stiffness_n_per_mm, where / "cell.yaml", slow_near_contact)
    workspace = where / "ws"
    command = [sys.executable, "-m", "cell.cli.main", "run", str(recipe.resolve()), "--cell", str(cell_path), "--workspace", str(workspace),
               "--insertions", str(cycles), "--no-learning", "--no-snapshots", "--seed", str(seed), "--initial-error-mm", str(initial_error_mm)]
    subprocess.run(command, cwd=checkout, capture_output=True, text=True, check=False)
    summaries = sorted(workspace.glob(f"*/{RUNS_DIR}/*/{SUMMARY_FILE}"))
    if not summaries:
        return ProbeRow(name, stiffness_n_per_mm, 0, 0, 0, None, None, None, "no run")
    summary = json.loads(summaries[-1].read_text(encoding="utf-8"))
    records = summary.get("records", [])
    inserted = [r for r in records if r["success"] and r.get("time_split_s")]
    spiral = sum(r["time_split_s"]["spiral_search"] for r in inserted)
    attempts = sum(r["attempts"] for r in inserted)
    peaks = [f for r in records for f in r.get("probe_forces_n") or [] if f > 0]
    return ProbeRow(name, stiffness_n_per_mm, len(records), sum(r["success"] for r in records), sum(r["attempts"] for r in records),
                    round(spiral / attempts, 4) if attempts else None,
                    round(statistics.median(peaks), 1) if peaks else None, round(max(peaks), 1) if peaks else None,
                    summary.get("fault") or summary.get("stopped"))
