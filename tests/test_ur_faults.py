"""The arm stops when anything goes wrong, a fault latches, the process never hangs: `cell run` on
the UR backend (ur_rtde against the loopback controller), read back from the controller's own log."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.conftest import ROOT, wait_for
from tests.loopback import LoopbackController
from tests.test_ur_cell import LED, loopback_world, summary_of
from tests.test_ur_cell import ur_cell as ur_cell  # the fixture

pytest.importorskip("rtde_control")

MOVE = re.compile(r"move \d+: (moveL|moveJ_IK|movePath)")
GRIPPER_COMMAND = re.compile(r"gripper: 'SET")
TRANSIT = re.compile(r"movePath of \d+ \([a-z ]*movej")  # a blended path with a joint move in it


def start_run(cell_path: Path, workspace: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "cell.cli.main", "run", str(LED), "--cell", str(cell_path), "--workspace", str(workspace),
         "--no-snapshots", "--no-learning", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "COLUMNS": "250", "PYTHONFAULTHANDLER": "1"},  # a hung run shows where, on SIGABRT
        # a test suite started in the background (`cmd &`) ignores SIGINT, and its children would inherit that
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def log_lines(log_dir: Path) -> list[str]:
    path = log_dir / "controller.log"
    return path.read_text().splitlines() if path.exists() else []


def moves(lines: list[str]) -> int:
    return sum(1 for line in lines if MOVE.search(line))


def commands_after(lines: list[str], marker: re.Pattern[str]) -> list[str]:
    """Motion and gripper commands the controller received after the first line matching `marker`."""
    first = next((i for i, line in enumerate(lines) if marker.search(line)), None)
    assert first is not None, f"no line matches {marker.pattern}"
    return [line for line in lines[first + 1:] if MOVE.search(line) or GRIPPER_COMMAND.search(line)]


def finish(process: subprocess.Popen[str], within_s: float) -> tuple[int, str]:
    started = time.monotonic()
    try:
        _, stderr = process.communicate(timeout=within_s)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
        _, stderr = process.communicate()
        pytest.fail(f"the process did not exit within {within_s} s:\n{stderr[-6000:]}")
    assert time.monotonic() - started <= within_s
    return process.returncode, stderr


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("error:")]


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_ctrl_c_mid_move_stops_the_arm_and_nothing_moves_after_it(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.1.1")
    with LoopbackController("127.78.1.1", loopback_world(cell_path, time_scale=1.0), log_dir=tmp_path / "ctl") as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "5")
        assert wait_for(lambda: moves(log_lines(tmp_path / "ctl")) >= 6, timeout_s=60), "the run never got going"
        transits = len(TRANSIT.findall("\n".join(log_lines(tmp_path / "ctl"))))
        assert wait_for(lambda: len(TRANSIT.findall("\n".join(log_lines(tmp_path / "ctl")))) > transits, timeout_s=60)
        sent_before = moves(log_lines(tmp_path / "ctl"))
        run.send_signal(signal.SIGINT)  # a path with a transit has just started: the arm is moving
        code, stderr = finish(run, within_s=10)
        assert ctl.alive
    lines = log_lines(tmp_path / "ctl")
    assert code == 130 and "interrupted:" in stderr and "Traceback" not in stderr
    assert moves(lines) == sent_before, "no move was started after Ctrl-C"
    last_move = max(i for i, line in enumerate(lines) if MOVE.search(line))
    stops = [i for i, line in enumerate(lines) if i > last_move and "stop a=" in line]
    assert stops, "the transit in progress was stopped"
    assert [line for line in lines[stops[0] + 1:] if MOVE.search(line) or GRIPPER_COMMAND.search(line)] == []


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_force_fault_latches_the_reject_branch_moves_nothing_and_the_run_exits_naming_it(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.1.2", {"max_force_n": 3.0})  # below the recipe's contact threshold: the first contact faults
    with LoopbackController("127.78.1.2", loopback_world(cell_path), log_dir=tmp_path / "ctl"):
        code, stderr = finish(start_run(cell_path, tmp_path / "ws", "--insertions", "3"), within_s=60)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "above the limit robot.max_force_n = 3.0 N" in errors[0], stderr
    assert commands_after(log_lines(tmp_path / "ctl"), re.compile(r"stop a=")) == [], "no retract, no reject, no release"
    summary = summary_of(tmp_path / "ws")
    assert "max_force_n" in summary["fault"] and not any(r["success"] for r in summary["records"])


@pytest.mark.slow
@pytest.mark.timeout(120, method="thread")
def test_a_move_timeout_latches_and_no_cycle_after_it_is_a_success(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.1.3", {"command_timeout_s": 0.05})
    with LoopbackController("127.78.1.3", loopback_world(cell_path), log_dir=tmp_path / "ctl"):
        code, stderr = finish(start_run(cell_path, tmp_path / "ws", "--insertions", "3"), within_s=60)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "did not finish within" in errors[0], stderr
    summary = summary_of(tmp_path / "ws")
    assert len(summary["records"]) == 1 and not summary["records"][0]["success"]
    assert commands_after(log_lines(tmp_path / "ctl"), re.compile(r"stop a=")) == []


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_frozen_stream_with_the_socket_open_exits_within_10_s_naming_the_stall(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.1.4")
    with LoopbackController("127.78.1.4", loopback_world(cell_path, time_scale=1.0), log_dir=tmp_path / "ctl") as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "5")
        assert wait_for(lambda: moves(log_lines(tmp_path / "ctl")) >= 4, timeout_s=60)
        os.kill(ctl.pid, signal.SIGSTOP)  # every socket stays open, nothing is sent or answered
        try:
            code, stderr = finish(run, within_s=10)
        finally:
            os.kill(ctl.pid, signal.SIGCONT)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "no fresh robot state" in errors[0], stderr


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_killed_controller_is_reported_as_the_first_cause_and_the_part_is_not_dropped(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.1.5")
    with LoopbackController("127.78.1.5", loopback_world(cell_path, time_scale=1.0), log_dir=tmp_path / "ctl") as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "5")
        assert wait_for(lambda: moves(log_lines(tmp_path / "ctl")) >= 5, timeout_s=60)
        ctl.kill()
        code, stderr = finish(run, within_s=10)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "connection lost" in errors[0] and "Broken pipe" not in errors[0], stderr


DESCENT = re.compile(r"moveL .* v=0\.01 ")  # the guarded probe (robot.probe_speed_mm_s = 10)


def descents(log_dir: Path) -> int:
    return sum(1 for line in log_lines(log_dir) if DESCENT.search(line))


def stopping_world(cell_path: Path) -> dict:
    return {**loopback_world(cell_path, time_scale=4.0), "unlock_delay_s": 4.0}  # 1 s of wall time


@pytest.mark.timeout(180, method="thread")
@pytest.mark.slow
def test_protective_stops_during_insertions_recover_until_the_limit_then_the_run_stops_saying_so(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.1.6", {"max_recoveries": 2})
    log_dir = tmp_path / "ctl"
    with LoopbackController("127.78.1.6", stopping_world(cell_path), log_dir=log_dir) as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "40")
        for stop in range(3):
            assert wait_for(lambda: descents(log_dir) >= 3, timeout_s=60), "no insertion attempt to stop"
            before = descents(log_dir)
            ctl.protective_stop()
            if stop < 2:  # recovered: the cell goes on searching
                assert wait_for(lambda b=before: descents(log_dir) > b + 3, timeout_s=60), f"no recovery from stop {stop + 1}"
        code, stderr = finish(run, within_s=30)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1, stderr
    assert "protective stop" in errors[0] and "2 automatic recoveries already made in this run (robot.max_recoveries)" in errors[0]
    summary = summary_of(tmp_path / "ws")
    assert len(summary["recoveries"]) == 2 and "protective stop" in summary["fault"]
    for recovery in summary["recoveries"]:
        assert "unlocked" in recovery["actions"] and "reject bin" in recovery["actions"]
    lines = log_lines(log_dir)
    assert sum("protective stop unlocked" in line for line in lines) == 2
    last_stop = max(i for i, line in enumerate(lines) if line.endswith("protective stop"))
    assert [line for line in lines[last_stop + 1:] if MOVE.search(line)] == [], "nothing moved after the third stop"


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_one_protective_stop_recovers_and_the_run_completes(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.1.7")
    log_dir = tmp_path / "ctl"
    with LoopbackController("127.78.1.7", stopping_world(cell_path), log_dir=log_dir) as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "3")
        assert wait_for(lambda: descents(log_dir) >= 2, timeout_s=60)
        ctl.protective_stop()
        code, stderr = finish(run, within_s=90)
    assert code == 0, stderr
    summary = summary_of(tmp_path / "ws")
    assert summary["complete"] and len(summary["recoveries"]) == 1 and "fault" not in summary
    assert summary["records"][-1]["success"], "the cycles after the recovery insert"


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_an_emergency_stop_is_never_recovered_automatically(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.1.8")
    log_dir = tmp_path / "ctl"
    with LoopbackController("127.78.1.8", stopping_world(cell_path), log_dir=log_dir) as ctl:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "5")
        assert wait_for(lambda: descents(log_dir) >= 2, timeout_s=60)
        ctl.emergency_stop()
        code, stderr = finish(run, within_s=10)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "emergency stop" in errors[0] and "not recovered automatically" in errors[0], stderr
    lines = log_lines(log_dir)
    assert commands_after(lines, re.compile(r"emergency stop$")) == []
    assert not any("unlock" in line for line in lines)


@pytest.mark.timeout(60, method="thread")
@pytest.mark.slow
def test_a_controller_silent_after_the_probe_fails_the_connect_within_10_s(ur_cell: Callable[..., Path], tmp_path: Path) -> None:
    cell_path = ur_cell("127.78.1.9", {"connect_timeout_s": 1.0})
    world = {**loopback_world(cell_path), "rtde_answered_connections": 1}  # the probe is answered, ur_rtde is not
    with LoopbackController("127.78.1.9", world, log_dir=tmp_path / "ctl"):
        started = time.monotonic()
        code, stderr = finish(start_run(cell_path, tmp_path / "ws", "--insertions", "1"), within_s=20)
        elapsed = time.monotonic() - started
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1 and "answered the connection probe, then went silent" in errors[0], stderr
    # the driver gives up after 3 x connect_timeout_s + 2 s = 5 s; the rest is starting the run's and the
    # driver's Python processes, 11.1-11.4 s in all on this 2-core machine (the same on the commit before
    # this bound was raised from 10 s): the check is that the run fails by itself, long before a hang's 60 s
    assert elapsed < 15, f"{elapsed:.1f} s"
    assert moves(log_lines(tmp_path / "ctl")) == 0


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_malformed_packet_that_crashes_ur_rtde_is_a_clean_fault_and_nothing_moves_after_it(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.2.1")
    world = {**loopback_world(cell_path, time_scale=1.0), "malformed_packet_after_s": 4.0}
    with LoopbackController("127.78.2.1", world, log_dir=tmp_path / "ctl"):
        code, stderr = finish(start_run(cell_path, tmp_path / "ws", "--insertions", "5"), within_s=40)
    errors = error_lines(stderr)
    assert code == 2 and len(errors) == 1, stderr
    assert "the robot driver process died (signal SIGABRT)" in errors[0], errors
    assert commands_after(log_lines(tmp_path / "ctl"), re.compile(r"packet whose size field")) == []


@pytest.mark.timeout(180, method="thread")
@pytest.mark.slow
def test_a_lost_connection_is_reconnected_with_backoff_when_the_controller_comes_back(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    cell_path = ur_cell("127.78.2.2")
    world = loopback_world(cell_path, time_scale=4.0)
    first = LoopbackController("127.78.2.2", world, log_dir=tmp_path / "ctl1").start()
    try:
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "3")
        assert wait_for(lambda: moves(log_lines(tmp_path / "ctl1")) >= 5, timeout_s=60)
        first.kill()  # the controller reboots
    finally:
        first.stop()
    with LoopbackController("127.78.2.2", world, log_dir=tmp_path / "ctl2"):
        code, stderr = finish(run, within_s=120)
    assert code == 0, stderr
    summary = summary_of(tmp_path / "ws")
    assert summary["complete"] and len(summary["recoveries"]) == 1
    assert "connection lost" in summary["recoveries"][0]["fault"] and "reconnected at attempt" in summary["recoveries"][0]["actions"]
    assert summary["records"][-1]["success"]


@pytest.mark.timeout(120, method="thread")
@pytest.mark.slow
def test_a_cycle_record_names_the_fault_that_failed_it_and_keeps_the_refusals_that_followed(
    ur_cell: Callable[..., Path], tmp_path: Path
) -> None:
    """A protective stop while the arm goes down to the part: the grasp's retry is refused (the
    fault is latched) until the cell recovers after the cycle. The record's cause is the stop."""
    cell_path = ur_cell("127.78.1.20")
    # the first move is one blended path: MoveToFeeder, DescendToPart's fast leg and its fine zone
    world = {**stopping_world(cell_path), "protective_stop_in_move": 1}
    with LoopbackController("127.78.1.20", world, log_dir=tmp_path / "ctl"):
        run = start_run(cell_path, tmp_path / "ws", "--insertions", "2")
        code, stderr = finish(run, within_s=90)
    assert code == 0, stderr
    summary = summary_of(tmp_path / "ws")
    failed, after = summary["records"]
    assert not failed["success"] and failed["outcome"] == "grasp_failed"
    assert failed["failure_reason"].startswith("DescendToPart: ") and "protective stop" in failed["failure_reason"]
    assert failed["failure_follow_ups"], "the grasp's retry was refused"
    assert all("(latched" in refusal and not refusal.startswith("DescendToPart") for refusal in failed["failure_follow_ups"])
    assert "protective stop" in summary["recoveries"][0]["fault"] and after["success"]
