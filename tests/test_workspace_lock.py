"""One writer per component: a second writer refuses at once, naming the first; a lock left by a
dead process is taken over; readers work beside a writer."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.errors import CellError
from core.workspace import WRITER_LOCK, WorkspaceBusy, component_writer
from tests.conftest import COMPONENTS, SIM_CELL, wait_for

ROOT = Path(__file__).resolve().parents[1]


def cell(*args: str) -> subprocess.CompletedProcess[str]:
    wide = {**os.environ, "COLUMNS": "250"}  # one table row per component
    return subprocess.run([sys.executable, "-m", "cell.cli.main", *args], cwd=ROOT, capture_output=True, text=True, timeout=300, env=wide)


def holder_pid(component_dir: Path) -> int | None:
    try:
        return int(json.loads((component_dir / WRITER_LOCK).read_text())["pid"])
    except (OSError, ValueError, KeyError):
        return None


def start_long_run(workspace: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "cell.cli.main", "run", str(COMPONENTS / "led.yaml"), "--cell", str(SIM_CELL), "--insertions", "500",
         "--no-learning", "--no-snapshots", "--initial-error-mm", "1.0", "--workspace", str(workspace)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )


@pytest.mark.slow  # 4-5 s: two processes of the cell, and its one-second bound is tight on a loaded machine
def test_a_second_writer_refuses_within_a_second_naming_the_first_and_readers_still_work(tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    first = start_long_run(workspace)
    try:
        assert wait_for(lambda: holder_pid(workspace / "led") == first.pid, timeout_s=60), "the first run holds the lock"
        for command in (["run", str(COMPONENTS / "led.yaml"), "--insertions", "1"], ["train", str(COMPONENTS / "led.yaml")]):
            started = time.monotonic()
            missing = cell(command[0], str(tmp_path / "missing.yaml"), "--workspace", str(workspace))
            process_start = time.monotonic() - started
            assert missing.returncode == 2, missing.stderr
            started = time.monotonic()
            second = cell(*command, "--workspace", str(workspace))
            elapsed = time.monotonic() - started - process_start
            assert second.returncode == 2, second.stderr
            errors = [line for line in second.stderr.splitlines() if line.startswith("error:")]
            assert len(errors) == 1 and f"pid {first.pid} (cell run " in errors[0], second.stderr
            assert elapsed < 1.0, f"refused {elapsed:.2f} s later than a run of a missing recipe ({process_start:.2f} s)"
        status = cell("status", str(workspace))
        assert status.returncode == 0 and "led" in status.stdout and f"pid {first.pid}" in status.stdout, status.stdout + status.stderr
        assert first.poll() is None, "the first run went on undisturbed"
    finally:
        first.kill()
        first.wait()


@pytest.mark.slow
def test_a_lock_left_by_a_killed_writer_is_taken_over(tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    first = start_long_run(workspace)
    assert wait_for(lambda: holder_pid(workspace / "led") == first.pid, timeout_s=60)
    os.kill(first.pid, signal.SIGKILL)
    first.wait()
    assert holder_pid(workspace / "led") == first.pid, "the dead writer's lock file is still there"
    after = cell("run", str(COMPONENTS / "led.yaml"), "--insertions", "1", "--no-learning", "--no-snapshots",
                 "--workspace", str(workspace))
    assert after.returncode == 0, after.stderr
    assert f"took over the writer lock left by pid {first.pid}" in " ".join(after.stderr.split())


def test_in_one_process_the_lock_nests_and_another_holder_is_refused(tmp_path: Path) -> None:
    component = tmp_path / "led"
    with component_writer(component, "run"), component_writer(component, "evaluate"):
        probe = subprocess.run(
            [sys.executable, "-c", "import sys; from pathlib import Path; from core.workspace import component_writer\n"
             "try:\n    component_writer(Path(sys.argv[1]), 'run').__enter__()\nexcept Exception as e:\n    print(type(e).__name__, e); sys.exit(3)",
             str(component)], cwd=ROOT, capture_output=True, text=True, timeout=60,
        )
        assert probe.returncode == 3 and probe.stdout.startswith("WorkspaceBusy") and f"pid {os.getpid()}" in probe.stdout
    with component_writer(component, "run"):  # released on leaving
        pass
    assert issubclass(WorkspaceBusy, CellError)


def test_the_lock_file_names_its_holder_while_held_and_nobody_after(tmp_path: Path) -> None:
    component = tmp_path / "c1"
    with component_writer(component, "run"):
        assert holder_pid(component) == os.getpid()
    assert holder_pid(component) is None
