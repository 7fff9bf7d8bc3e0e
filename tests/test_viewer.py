"""The viewer's data: crops kept per servo iteration, the run log, py_trees_js's shape, `cell view`'s
bad input, and what its server answers (the page itself: test_viewer_browser.py)."""

from __future__ import annotations

import json
import shutil
import socket
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from benchmarks.cell_process import CellProcess, get_json
from cell.cli.main import app
from cell.viewer.hosts import host_name, served_names
from cell.viewer.pytrees_js import to_pytrees_js
from cell.viewer.run_log import RunLog


def run_cli(args: list[str]) -> tuple[int, str]:
    result = CliRunner().invoke(app, args)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def tick_lines(run_dir: Path) -> list[dict]:
    records = [json.loads(line) for line in (run_dir / "snapshots.jsonl").read_text().splitlines()]
    return [r for r in records if r["type"] == "tick"]


def records_of(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "summary.json").read_text())["records"]


@pytest.fixture(scope="module")
def served(viewer_run: Path) -> Iterator[tuple[str, str]]:
    """(url, run id) of `cell view RUN_DIR` on a free port."""
    with CellProcess("view", str(viewer_run), "--port", "0") as process:
        yield process.wait_for_url(), "led/runs/" + viewer_run.name


@pytest.mark.slow
def test_every_servo_iteration_keeps_the_crops_it_saw(viewer_run: Path) -> None:
    servoed = [r for r in records_of(viewer_run) if r["servo_used"]]
    assert servoed, "the recorded run servoes"
    geometry = json.loads((viewer_run / "crops" / "geometry.json").read_text())["led"]
    assert set(geometry) == {"cam_left", "cam_right"}
    for record in servoed:
        for iteration in record["servo_iterations"]:
            assert set(iteration["crops"]) == {"cam_left", "cam_right"}
            for camera, name in iteration["crops"].items():
                image = cv2.imread(str(viewer_run / name))
                assert image is not None and image.shape == (64, 64, 3), name
                assert image.std() > 5, f"{name}: a rendered crop, not a blank one"
                along = np.hypot(*geometry[camera]["error_direction_px_per_mm"])
                assert 0.5 * 64 / 5.0 < along <= 64 / 5.0 + 1e-6, "a 1 mm move along u_j at the crop's 12.8 px/mm"
    files = sorted((viewer_run / "crops").glob("*.jpg"))
    assert len(files) == 2 * sum(len(r["servo_iterations"]) for r in servoed)
    assert sum(f.stat().st_size for f in files) / len(files) < 8_000, "crops stay small"


def test_the_timeline_has_every_tick_cycle_failure_and_event(viewer_run: Path) -> None:
    log = RunLog(viewer_run)
    log.refresh()
    ticks = tick_lines(viewer_run)
    timeline = log.timeline()
    assert timeline["total"] == len(ticks) and [t[0] for t in timeline["ticks"]] == [t["tick"] for t in ticks]
    records = records_of(viewer_run)
    failed = [r["index"] for r in records if not r["success"]]
    assert failed and len(failed) < len(records), "the recorded run has failed and inserted cycles"
    for cycle in timeline["cycles"]:
        if cycle["cycle"] in failed:
            assert ticks[cycle["failed_at"]]["root_status"] == "FAILURE" and ticks[cycle["failed_at"]]["cycle"] == cycle["cycle"]
        else:
            assert cycle["failed_at"] is None and cycle["success"] is True
    events = {e["event"]: e["tick_index"] for e in timeline["events"]}
    assert events["run_started"] == 0 and events["run_finished"] == len(ticks) - 1
    assert log.timeline(since=len(ticks) - 2)["ticks"] == timeline["ticks"][-2:]


def test_a_tick_in_py_trees_js_shape_is_the_recorded_tick(viewer_run: Path) -> None:
    log = RunLog(viewer_run)
    log.refresh()
    ticks = tick_lines(viewer_run)
    servo_tick = next(i for i, t in enumerate(ticks)
                      if any(c["key"] == "/cycle/servo_iterations" and c["by"] == "VisualServo" for c in t["blackboard"]))
    snapshot = log.snapshot(servo_tick)
    shape = to_pytrees_js(snapshot, log.structure or [])
    behaviours = shape["behaviours"]
    assert len(behaviours) == len(log.structure or [])
    letters = {"S": "SUCCESS", "F": "FAILURE", "R": "RUNNING", "I": "INVALID"}
    assert [behaviours[str(i + 1)]["status"] for i in range(len(behaviours))] == [letters[c] for c in ticks[servo_tick]["status"]]
    for behaviour in behaviours.values():
        assert set(behaviour) == {"id", "status", "name", "colour", "children", "data"}
        assert all(child in behaviours for child in behaviour["children"])
    parents = [b for b in behaviours.values() for _ in b["children"]]
    assert len(parents) == len(behaviours) - 1, "every node but the root is somebody's child"
    running = [k for k, b in behaviours.items() if b["status"] == "RUNNING"]
    assert shape["visited_path"] == running and running[0] == "1"
    servo = next(b for b in behaviours.values() if b["name"] == "VisualServo")
    assert "/cycle/servo_iterations" in servo["data"]["Blackboard"]
    assert shape["blackboard"]["data"]["/cycle/servo_iterations"] == servo["data"]["Blackboard"]["/cycle/servo_iterations"]


def test_the_run_log_reads_lines_only_once_they_are_complete(tmp_path: Path, viewer_run: Path) -> None:
    lines = (viewer_run / "snapshots.jsonl").read_text().splitlines(keepends=True)
    run = tmp_path / "run"
    run.mkdir()
    path = run / "snapshots.jsonl"
    path.write_text(lines[0] + lines[1] + lines[2][:20])
    log = RunLog(run)
    log.refresh()
    assert len(log.ticks) == 1 and log.torn_tail() is not None and log.warnings == []
    with path.open("a") as stream:
        stream.write(lines[2][20:] + "{not json\n" + lines[3])
    log.refresh()
    assert [t["tick"] for t in log.ticks] == [json.loads(lines[1])["tick"], json.loads(lines[2])["tick"], json.loads(lines[3])["tick"]]
    assert log.torn_tail() is None and len(log.warnings) == 1 and "line 4 is not valid JSON" in log.warnings[0]


def test_cell_view_of_a_run_with_a_torn_last_line_warns_and_serves_the_rest(tmp_path: Path, viewer_run: Path) -> None:
    run = tmp_path / "torn"
    shutil.copytree(viewer_run, run)
    complete = len(tick_lines(run))
    with (run / "snapshots.jsonl").open("a") as stream:
        stream.write('{"type": "tick", "tick": 99')
    with CellProcess("view", str(run), "--port", "0") as process:
        url = process.wait_for_url()
        assert "warning:" in process.output and "is incomplete" in process.output
        start = get_json(url + "api/start")
        assert start["kind"] == "run"
        timeline = get_json(url + "api/timeline?" + urllib.parse.urlencode({"run": start["run"]}))
        assert timeline["total"] == complete


def test_cell_view_refuses_a_missing_directory_and_a_port_in_use_with_one_line(tmp_path: Path, viewer_run: Path) -> None:
    code, output = run_cli(["view", str(tmp_path / "nowhere")])
    assert code == 2 and output.strip().count("\n") == 0
    assert output.startswith("error:") and "nowhere: no such run directory or workspace" in output
    code, output = run_cli(["view", str(tmp_path)])
    assert code == 2 and "neither a run directory" in output and output.strip().count("\n") == 0
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        code, output = run_cli(["view", str(viewer_run), "--port", str(port)])
    assert code == 2 and f"port {port} on 127.0.0.1 is in use" in output and output.strip().count("\n") == 0


def test_snapshots_prints_failed_ticks_as_py_trees_js_lines(viewer_run: Path) -> None:
    code, output = run_cli(["snapshots", str(viewer_run), "--failures", "--py-trees-js"])
    failed = [t for t in tick_lines(viewer_run) if t["root_status"] == "FAILURE"]
    lines = output.strip().splitlines()
    assert code == 0 and len(lines) == len(failed) > 0
    for line, tick in zip(lines, failed, strict=True):
        shape = json.loads(line)
        assert shape["behaviours"]["1"]["status"] == "FAILURE" and shape["timestamp"] == tick["sim_time_s"]


def test_the_server_draws_plots_serves_crops_and_nothing_outside_the_workspace(served: tuple[str, str], viewer_run: Path) -> None:
    url, run = served
    query = urllib.parse.urlencode({"run": run})
    for plot in ("cycles", "monitor", "phases"):
        with urllib.request.urlopen(f"{url}plot/{plot}.svg?{query}", timeout=30) as response:
            assert response.headers["content-type"].startswith("image/svg+xml") and b"<svg" in response.read()
    workspace = get_json(url + "api/workspace")
    [led] = workspace["components"]
    assert led["servo"]["enabled"] is True and led["models"] and led["runs"][0]["id"] == run
    with urllib.request.urlopen(url + "plot/training.svg?" + urllib.parse.urlencode({"model": led["models"][-1]["id"]}), timeout=30) as response:
        assert b"held-out RMSE" in response.read()
    crop = next(r for r in records_of(viewer_run) if r["servo_used"])["servo_iterations"][0]["crops"]["cam_left"]
    with urllib.request.urlopen(url + "api/file?" + urllib.parse.urlencode({"path": f"{run}/{crop}"}), timeout=10) as response:
        assert response.read() == (viewer_run / crop).read_bytes()
    for outside in ("../../../../etc/passwd", f"{run}/summary.json"):
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(url + "api/file?" + urllib.parse.urlencode({"path": outside}), timeout=10)
        assert refused.value.code in (403, 404)


def answer(url: str, host: str, origin: str | None = None) -> tuple[int, dict[str, str], str]:
    """Status, headers and body of GET `url` with this Host header."""
    headers = {"Host": host, **({"Origin": origin} if origin else {})}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=10) as response:
            return response.status, dict(response.headers), response.read().decode()
    except urllib.error.HTTPError as refused:
        return refused.code, dict(refused.headers), refused.read().decode()


@pytest.fixture
def bare_workspace(tmp_path: Path) -> Path:
    """A workspace with one component and nothing run yet: enough to serve."""
    (tmp_path / "ws" / "led").mkdir(parents=True)
    (tmp_path / "ws" / "led" / "servo.json").write_text(json.dumps({"enabled": False}))
    return tmp_path / "ws"


def test_the_viewer_answers_only_the_names_of_the_address_it_serves_and_sends_no_cors_headers(bare_workspace: Path) -> None:
    """A page elsewhere whose name resolves to 127.0.0.1 (DNS rebinding) sends its own name as Host."""
    with CellProcess("view", str(bare_workspace), "--port", "0") as process:
        url = process.wait_for_url()
        assert_served_hosts_only(url)


def assert_served_hosts_only(url: str) -> None:
    port = urllib.parse.urlsplit(url).port
    api = url + "api/start"
    for own in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
        status, headers, _ = answer(api, own, origin="http://attacker.example")
        assert status == 200, own
        assert not any(name.lower().startswith("access-control-") for name in headers), headers
    for other in (f"attacker.example:{port}", "attacker.example", f"127.0.0.1.attacker.example:{port}", ""):
        status, headers, body = answer(api, other)
        assert status == 403, other
        assert "is not one this viewer serves" in body and "--allow-host" in body
        assert not any(name.lower().startswith("access-control-") for name in headers), headers


def test_a_host_name_the_user_allows_is_answered_and_no_other(bare_workspace: Path) -> None:
    with CellProcess("view", str(bare_workspace), "--port", "0", "--allow-host", "cell-7.plant.example") as process:
        url = process.wait_for_url()
        port = urllib.parse.urlsplit(url).port
        assert answer(url + "api/start", f"cell-7.plant.example:{port}")[0] == 200
        assert answer(url + "api/start", f"cell-8.plant.example:{port}")[0] == 403


def test_host_names_are_read_without_port_or_case_and_a_wildcard_address_serves_this_machines_names() -> None:
    assert host_name("Example.COM:8765") == "example.com" and host_name("[::1]:8765") == "::1" and host_name("::1") == "::1"
    assert served_names("127.0.0.1") == {"127.0.0.1", "localhost", "::1"}
    assert served_names("192.168.3.7") == {"192.168.3.7"}
    everywhere = served_names("0.0.0.0", ["Viewer.Plant:80"])
    assert {"localhost", socket.gethostname().lower(), "viewer.plant"} <= everywhere and "attacker.example" not in everywhere


def test_another_address_than_localhost_is_served_with_a_warning(viewer_run: Path) -> None:
    with CellProcess("view", str(viewer_run), "--host", "127.0.0.2", "--port", "0") as process:
        url = process.wait_for_url()
        assert url.startswith("http://127.0.0.2:")
        assert "warning: the viewer listens on 127.0.0.2: anyone who can reach it can read" in process.output
        assert get_json(url + "api/start")["kind"] == "run"


def test_an_evaluation_directory_shows_fig_7_drawn_from_its_report(tmp_path: Path, viewer_run: Path) -> None:
    evaluation = tmp_path / "eval"
    evaluation.mkdir()
    records = records_of(viewer_run)
    (evaluation / "evaluation.json").write_text(json.dumps({"components": {"led": {"records": {"vs": records}}}}))
    with CellProcess("view", str(evaluation), "--port", "0") as process:
        url = process.wait_for_url()
        start = get_json(url + "api/start")
        assert start["kind"] == "evaluation"
        report = get_json(url + "api/evaluation?" + urllib.parse.urlencode({"evaluation": start["evaluation"]}))
        assert report["components"] == ["led"] and report["markdown"] is None
        with urllib.request.urlopen(url + "api/file?" + urllib.parse.urlencode({"path": report["figure"]}), timeout=30) as response:
            figure = response.read()
    assert figure.startswith(b"\x89PNG") and figure == (evaluation / "error_vs_time.png").read_bytes()
