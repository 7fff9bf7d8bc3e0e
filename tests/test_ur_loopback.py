"""The real ur_rtde 1.6.5 client against the loopback UR controller (tests/loopback).

Every ur_rtde object is disconnected before it is dropped: destroying one after its controller vanished can abort the
process.  Commands that wait for the controller (moveL, stopL, ...) are never sent to a dead controller: ur_rtde then
waits on its last, stale state for up to 300 s.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from tests.conftest import wait_for
from tests.loopback import LoopbackController

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")

DOWN = [0.0, 3.14159, 0.0]
HOLE = (0.10, 0.20)
FEEDER = (0.30, 0.10, 0.02)
WORLD: dict[str, Any] = {
    "initial_tcp": [0.10, 0.20, 0.05, *DOWN],
    "board_z": 0.0,
    "holes": [{"x": HOLE[0], "y": HOLE[1], "radius": 0.0001}],
    "feeders": [{"x": FEEDER[0], "y": FEEDER[1], "z": FEEDER[2], "radius": 0.002}],
    "stiffness_n_per_m": 20000.0,
    "protective_stop_force_n": 150.0,
    "time_scale": 4.0,
}
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7


@dataclass
class Arm:
    ctl: LoopbackController
    control: Any
    receive: Any

    def pose(self) -> list[float]:
        return list(self.receive.getActualTCPPose())

    def force_z(self) -> float:
        return float(self.receive.getActualTCPForce()[2])

    def move(self, x: float, y: float, z: float, speed: float = 0.5) -> bool:
        return bool(self.control.moveL([x, y, z, *DOWN], speed, 2.0, False))

    def reaches(self, xyz: list[float], tol: float = 1e-9) -> bool:
        """The receive interface shows the TCP at ``xyz`` (it may trail the control interface by an RTDE cycle)."""
        return wait_for(lambda: max(abs(a - b) for a, b in zip(self.pose()[:3], xyz, strict=True)) <= tol, 1.0)

    def async_running(self) -> bool:
        return bool(self.control.getAsyncOperationProgressEx().isAsyncOperationRunning())


def connect(ctl: LoopbackController) -> Arm:
    control = rtde_control.RTDEControlInterface(ctl.host)
    receive = rtde_receive.RTDEReceiveInterface(ctl.host)
    return Arm(ctl, control, receive)


def disconnect(arm: Arm) -> None:
    arm.control.disconnect()
    arm.receive.disconnect()


@pytest.fixture(scope="module")
def arm() -> Iterator[Arm]:
    with LoopbackController("127.77.0.1", WORLD) as ctl:
        connected = connect(ctl)
        yield connected
        disconnect(connected)


@pytest.fixture
def own_arm() -> Iterator[Arm]:
    """A controller of its own, for tests that break it."""
    with LoopbackController("127.77.0.2", WORLD) as ctl:
        connected = connect(ctl)
        yield connected
        disconnect(connected)


def dashboard(host: str, command: str) -> str:
    with socket.create_connection((host, 29999), timeout=5) as sock, sock.makefile("rb") as reader:
        reader.readline()
        sock.sendall(command.encode() + b"\n")
        return reader.readline().decode().strip()


def gripper(sock: socket.socket, reader: Any, line: str) -> str:
    sock.sendall(line.encode() + b"\n")
    return str(reader.readline().decode().strip())


@pytest.mark.timeout(60, method="thread")
def test_both_interfaces_connect_and_report_a_healthy_robot(arm: Arm) -> None:
    assert arm.control.isConnected() and arm.receive.isConnected()
    assert arm.control.isProgramRunning()
    assert arm.receive.getSafetyMode() == SAFETY_NORMAL
    assert arm.receive.getRobotMode() == 7
    assert not arm.receive.isProtectiveStopped() and not arm.receive.isEmergencyStopped()
    assert arm.receive.getSafetyStatusBits() == 1
    first = arm.receive.getTimestamp()
    assert wait_for(lambda: arm.receive.getTimestamp() > first)


@pytest.mark.timeout(60, method="thread")
def test_synchronous_movel_ends_at_the_target(arm: Arm) -> None:
    assert arm.move(0.15, 0.25, 0.04)
    assert arm.reaches([0.15, 0.25, 0.04])
    assert arm.pose()[3:] == pytest.approx(DOWN, abs=1e-9)
    assert arm.move(0.10, 0.20, 0.05)
    assert arm.reaches([0.10, 0.20, 0.05])


@pytest.mark.timeout(60, method="thread")
def test_asynchronous_movel_reports_progress_until_done(arm: Arm) -> None:
    assert arm.move(0.10, 0.20, 0.05)
    started = time.monotonic()
    assert arm.control.moveL([0.16, 0.20, 0.05, *DOWN], 0.2, 2.0, True)
    assert time.monotonic() - started < 0.2
    assert arm.async_running() and arm.control.getAsyncOperationProgress() >= 0
    assert 0.10 <= arm.pose()[0] < 0.16
    assert wait_for(lambda: not arm.async_running())
    assert arm.control.getAsyncOperationProgress() < 0
    assert arm.reaches([0.16, 0.20, 0.05])


@pytest.mark.timeout(60, method="thread")
def test_descent_off_the_hole_pushes_harder_until_stopl(arm: Arm) -> None:
    assert arm.move(0.12, 0.20, 0.002)
    assert arm.control.zeroFtSensor()
    assert arm.control.moveL([0.12, 0.20, -0.02, *DOWN], 0.002, 2.0, True)
    assert wait_for(lambda: arm.force_z() > 20.0)
    earlier = arm.force_z()
    assert wait_for(lambda: arm.force_z() > earlier + 10.0)
    pressed = arm.pose()[2], arm.force_z()
    assert pressed[0] < 0 and pressed[1] == pytest.approx(20000.0 * -pressed[0], rel=0.2), "the arm holds its path, the stack compresses"
    assert arm.async_running()
    arm.control.stopL(2.0)
    assert not arm.async_running()
    held = arm.force_z()
    time.sleep(0.1)
    assert arm.force_z() == pytest.approx(held, abs=1.0)
    assert held < 150.0 and not arm.receive.isProtectiveStopped()
    assert arm.move(0.12, 0.20, 0.01)
    assert arm.force_z() == pytest.approx(0.0, abs=1e-6)


@pytest.mark.timeout(60, method="thread")
def test_descent_into_the_hole_goes_below_the_board_freely(arm: Arm) -> None:
    assert arm.move(HOLE[0], HOLE[1], 0.005)
    assert arm.control.zeroFtSensor()
    assert arm.move(HOLE[0], HOLE[1], -0.004, speed=0.05)
    assert arm.reaches([HOLE[0], HOLE[1], -0.004])
    assert abs(arm.force_z()) < 0.5
    assert arm.move(HOLE[0], HOLE[1], 0.01)


@pytest.mark.timeout(60, method="thread")
def test_gripper_grabs_a_part_at_the_feeder_only(arm: Arm) -> None:
    with socket.create_connection((arm.ctl.host, 63352), timeout=5) as sock, sock.makefile("rb") as reader:
        assert gripper(sock, reader, "SET ACT 1") == "ack"
        assert wait_for(lambda: gripper(sock, reader, "GET STA") == "STA 3")
        assert gripper(sock, reader, "SET GTO 1") == "ack"
        assert arm.move(0.20, 0.20, 0.03)
        assert gripper(sock, reader, "SET POS 255 SPE 255 FOR 150") == "ack"
        assert wait_for(lambda: gripper(sock, reader, "GET OBJ") == "OBJ 3")
        assert gripper(sock, reader, "GET POS") == "POS 255"
        assert gripper(sock, reader, "SET POS 0") == "ack"
        assert wait_for(lambda: gripper(sock, reader, "GET POS") == "POS 0")
        assert arm.move(FEEDER[0], FEEDER[1], FEEDER[2] + 0.001)
        assert gripper(sock, reader, "SET POS 255") == "ack"
        assert wait_for(lambda: gripper(sock, reader, "GET OBJ") == "OBJ 2")
        assert gripper(sock, reader, "GET POS") == "POS 227"
        assert gripper(sock, reader, "GET FLT") == "FLT 00"
        assert gripper(sock, reader, "SET POS 0") == "ack"
        assert wait_for(lambda: gripper(sock, reader, "GET OBJ") == "OBJ 3")


@pytest.mark.timeout(60, method="thread")
def test_sigusr1_protective_stop_halts_moves_until_unlocked(own_arm: Arm) -> None:
    arm = own_arm
    start = arm.pose()
    assert arm.control.moveL([0.10, 0.20, 0.15, *DOWN], 0.05, 2.0, True)
    assert wait_for(lambda: arm.pose() != start), "the move is under way"
    arm.ctl.protective_stop()
    assert wait_for(lambda: arm.receive.isProtectiveStopped())
    assert arm.receive.getSafetyMode() == SAFETY_PROTECTIVE_STOP
    stopped_at = arm.pose()
    time.sleep(0.1)
    assert arm.pose() == stopped_at
    assert not arm.move(0.10, 0.20, 0.10)
    assert arm.control.isConnected() and not arm.control.isProgramRunning()
    assert dashboard(arm.ctl.host, "unlock protective stop") == "Protective stop releasing"
    assert wait_for(lambda: arm.receive.getSafetyMode() == SAFETY_NORMAL)
    assert arm.control.reuploadScript()
    assert wait_for(lambda: arm.control.isProgramRunning())
    assert arm.move(0.10, 0.20, 0.10)


@pytest.mark.timeout(60, method="thread")
def test_pushing_past_the_force_limit_is_a_protective_stop(own_arm: Arm) -> None:
    arm = own_arm
    assert arm.move(0.12, 0.20, 0.001)
    assert not arm.move(0.12, 0.20, -0.05, speed=0.05)
    assert wait_for(lambda: bool(arm.receive.isProtectiveStopped()), 1.0), "receive may trail control by a cycle"
    stopped_at = arm.pose()[2]
    assert 20000.0 * -stopped_at > 150.0, "it stopped where the stack's force passed the protective limit"
    time.sleep(0.1)
    assert arm.pose()[2] == pytest.approx(stopped_at, abs=1e-9), "and holds there"


@pytest.mark.timeout(60, method="thread")
def test_sigusr2_is_an_emergency_stop(own_arm: Arm) -> None:
    arm = own_arm
    arm.ctl.emergency_stop()
    assert wait_for(lambda: arm.receive.isEmergencyStopped())
    assert arm.receive.getSafetyMode() == SAFETY_ROBOT_EMERGENCY_STOP
    assert arm.receive.getRobotMode() == 3
    assert not arm.move(0.10, 0.20, 0.10)


@pytest.mark.timeout(60, method="thread")
def test_controller_dying_mid_move_disconnects_both_interfaces() -> None:
    with LoopbackController("127.77.0.3", WORLD, die_after_moves=2) as ctl:
        arm = connect(ctl)
        try:
            assert arm.move(0.10, 0.20, 0.06)
            assert arm.control.moveL([0.10, 0.20, 0.10, *DOWN], 0.05, 2.0, True)
            assert wait_for(lambda: not ctl.alive)
            assert wait_for(lambda: not arm.control.isConnected() and not arm.receive.isConnected())
            assert 0.06 < arm.pose()[2] < 0.10
        finally:
            disconnect(arm)
