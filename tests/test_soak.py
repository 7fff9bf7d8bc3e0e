"""The soak's instruments: a process's memory, files, threads and its children's memory read from
/proc, and slopes taken after a warm-up."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from benchmarks.soak import Sample, process_sample, run_soak, slopes
from tests.conftest import COMPONENTS, ROOT


def test_a_process_is_sampled_with_its_children(tmp_path: Path) -> None:
    (tmp_path / "ws").mkdir()
    (tmp_path / "ws" / "records.bin").write_bytes(b"\0" * 3 * 2**20)
    child = subprocess.Popen([sys.executable, "-c", "import time; b = bytearray(60 * 2**20); time.sleep(30)"])
    try:
        for _ in range(100):
            sample = process_sample(os.getpid(), 4, 1.5, tmp_path / "ws")
            if sample.children_rss_mb >= 60:
                break
            subprocess.run(["sleep", "0.1"], check=True)
    finally:
        child.kill()
        child.wait()
    assert sample.board == 4 and sample.rss_mb > 10 and sample.children_rss_mb >= 60
    assert sample.open_files >= 3 and sample.threads >= 1 and sample.disk_mb == pytest.approx(3.0, abs=0.01)


def test_slopes_are_taken_after_the_warm_up_per_hundred_boards() -> None:
    samples = [Sample(board, board * 10.0, 300.0 + (50.0 if board < 5 else 0.0) + 0.02 * board, 0.0, 40, 12 + (board > 6), 100 + 2.5 * board)
               for board in range(40)]
    result = slopes(samples, warmup_boards=8)
    assert result.rss_mb_per_100_boards == pytest.approx(2.0, abs=1e-6), "the warm-up's step is not a slope"
    assert result.open_files_per_100_boards == pytest.approx(0.0, abs=1e-9) and result.threads_per_100_boards == pytest.approx(0.0, abs=1e-9)
    assert result.disk_mb_per_board == pytest.approx(2.5)
    with pytest.raises(ValueError, match="no slope"):
        slopes(samples[:9], warmup_boards=8)


@pytest.mark.slow
def test_a_short_soak_holds_memory_files_threads_and_disk_flat(write_cell: Callable[..., Path], tmp_path: Path) -> None:
    """40 boards of two components, snapshots on and archived every 5 boards: after a warm-up,
    no board leaves a file, a thread or memory behind, and the disk grows only by what is kept."""
    job = yaml.safe_load((ROOT / "configs" / "boards" / "five-components.yaml").read_text())
    job["components"] = [str(COMPONENTS / "ph.yaml"), str(COMPONENTS / "led.yaml")]
    job_path = tmp_path / "two.yaml"
    job_path.write_text(yaml.safe_dump(job))
    cell = write_cell({"records": {"rotate_every_cycles": 5, "sample_every_cycles": 10}})
    samples, code, output = run_soak(job_path, 40, cell, tmp_path / "ws", 0, [], extra=["--no-learning"])
    assert code == 0, output
    assert len(samples) == 40
    result = slopes(samples, warmup_boards=10)
    assert result.open_files_per_100_boards < 3 and result.threads_per_100_boards < 3, result  # one left behind a board: 100
    assert result.rss_mb_per_100_boards < 30, result  # a leak of 0.3 MB a board fails
    disk = [s.disk_mb for s in samples]
    # Unarchived, a board of these two components leaves about 0.05 MB of snapshots (measured): 2 MB by board 40.
    assert result.disk_mb_per_board < 0.01, result
    assert disk[-1] < 2 * max(disk[:10]), f"archiving keeps the workspace near its first boards' size: {disk}"
