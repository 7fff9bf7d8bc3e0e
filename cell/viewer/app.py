"""The viewer's web app (starlette): the page, its static files, and a JSON API over what a served
directory holds. Every path a request names is resolved inside the served root."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from cell.viewer import plots
from cell.viewer.hosts import LOOPBACK_NAMES, ServedHostsOnly
from cell.viewer.pytrees_js import to_pytrees_js
from cell.viewer.run_log import RunLog, is_run_dir
from cell.viewer.workspace_index import (
    EVALUATION_FILE,
    ViewerInputError,
    ViewTarget,
    gate_thresholds,
    insertion_strip,
    newest_run,
    workspace_summary,
)
from core.workspace import CROPS_DIR, METRICS_FILE

STATIC = Path(__file__).parent / "static"
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".svg"}


class ViewerState:
    """The served target and the run logs opened so far (one per run directory)."""

    def __init__(self, target: ViewTarget, live_component: str | None = None, live_since: float | None = None) -> None:
        """`live_component`: the page follows that component's newest run begun at or after the
        wall-clock time `live_since` (`cell run --view`; by default, now)."""
        self.target = target
        self.live_component = live_component
        self.live_since = time.time() if live_since is None else live_since
        self._logs: dict[Path, RunLog] = {}
        self._lock = threading.Lock()

    def resolve(self, relative: str | None) -> Path:
        if not relative:
            raise HTTPException(400, "missing path")
        path = (self.target.root / relative).resolve()
        if path != self.target.root and self.target.root not in path.parents:
            raise HTTPException(403, f"{relative}: outside the served directory")
        if not path.exists():
            raise HTTPException(404, f"{relative}: not found")
        return path

    def run_log(self, relative: str | None) -> RunLog:
        path = self.resolve(relative)
        if not is_run_dir(path):
            raise HTTPException(404, f"{relative}: not a run directory")
        with self._lock:
            log = self._logs.get(path)
            if log is None:
                log = self._logs[path] = RunLog(path)
        log.refresh()
        return log

    def start(self) -> dict[str, Any]:
        target = self.target
        start: dict[str, Any] = {"kind": target.kind, "root": str(target.root), "live": self.live_component is not None}
        if target.kind == "run":
            start["run"] = target.relative(target.start)
        elif target.kind == "evaluation":
            start["evaluation"] = target.relative(target.start)
        if self.live_component is not None:
            newest = newest_run(target.root, self.live_component)
            begun_since = newest is not None and newest.stat().st_mtime >= self.live_since
            start["run"] = target.relative(newest) if newest is not None and begun_since else None
            start["component"] = self.live_component
        return start


def _state(request: Request) -> ViewerState:
    state: ViewerState = request.app.state.viewer
    return state


def _int(request: Request, name: str, default: int | None = None) -> int:
    value = request.query_params.get(name)
    if value is None:
        if default is None:
            raise HTTPException(400, f"missing {name}")
        return default
    try:
        return int(value)
    except ValueError:
        raise HTTPException(400, f"{name} must be an integer") from None


def index(request: Request) -> Response:
    return FileResponse(STATIC / "index.html")


def api_start(request: Request) -> Response:
    return JSONResponse(_state(request).start())


def api_workspace(request: Request) -> Response:
    state = _state(request)
    return JSONResponse(workspace_summary(state.target))


def api_timeline(request: Request) -> Response:
    log = _state(request).run_log(request.query_params.get("run"))
    return JSONResponse(log.timeline(_int(request, "since", 0)))


def api_tick(request: Request) -> Response:
    log = _state(request).run_log(request.query_params.get("run"))
    try:
        snapshot = log.snapshot(_int(request, "index"))
    except IndexError as exc:
        raise HTTPException(404, str(exc)) from None
    assert log.structure is not None
    snapshot["py_trees_js"] = to_pytrees_js(snapshot, log.structure)
    return JSONResponse(snapshot)


def api_crop_geometry(request: Request) -> Response:
    run = _state(request).resolve(request.query_params.get("run"))
    path = run / CROPS_DIR / "geometry.json"
    return JSONResponse(json.loads(path.read_text(encoding="utf-8")) if path.exists() else {})


def api_insertion(request: Request) -> Response:
    state = _state(request)
    component_dir = state.resolve(request.query_params.get("component"))
    try:
        strip = insertion_strip(component_dir, _int(request, "insertion"))
    except ViewerInputError as exc:
        raise HTTPException(404, str(exc)) from None
    for sample in strip["samples"]:
        for camera in sample["cameras"].values():
            camera["image"] = state.target.relative(camera["image"])
    return JSONResponse(strip)


def api_file(request: Request) -> Response:
    path = _state(request).resolve(request.query_params.get("path"))
    if path.suffix.lower() not in IMAGE_SUFFIXES and path.name != "evaluation.md":
        raise HTTPException(403, f"{path.name}: only images and evaluation.md are served")
    return FileResponse(path)


def _svg(data: bytes) -> Response:
    return Response(data, media_type="image/svg+xml", headers={"Cache-Control": "no-store"})


def plot_cycles(request: Request) -> Response:
    log = _state(request).run_log(request.query_params.get("run"))
    return _svg(plots.cycles_plot([log.records[k] for k in sorted(log.records)]))


def plot_phases(request: Request) -> Response:
    log = _state(request).run_log(request.query_params.get("run"))
    return _svg(plots.phases_plot(list(log.cycle_records)))


def plot_monitor(request: Request) -> Response:
    log = _state(request).run_log(request.query_params.get("run"))
    return _svg(plots.monitor_plot([log.records[k] for k in sorted(log.records)]))


def plot_training(request: Request) -> Response:
    model_dir = _state(request).resolve(request.query_params.get("model"))
    try:
        metrics = json.loads((model_dir / METRICS_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise HTTPException(404, f"{model_dir.name}: no readable metrics.json ({exc})") from None
    return _svg(plots.training_plot(metrics, gate_thresholds(model_dir.parent.parent)))


def api_evaluation(request: Request) -> Response:
    state = _state(request)
    directory = state.resolve(request.query_params.get("evaluation"))
    report = json.loads((directory / EVALUATION_FILE).read_text(encoding="utf-8"))
    figure = directory / "error_vs_time.png"
    if not figure.exists():
        from cell.evaluation.report import plot

        plot(report, figure)
    markdown = directory / "evaluation.md"
    return JSONResponse({
        "figure": state.target.relative(figure),
        "markdown": markdown.read_text(encoding="utf-8") if markdown.exists() else None,
        "components": sorted(report.get("components", {})),
    })


def create_app(state: ViewerState, hosts: frozenset[str] = LOOPBACK_NAMES) -> Starlette:
    """The viewer's routes, answering only requests whose Host header names one of `hosts`."""
    app = Starlette(middleware=[Middleware(ServedHostsOnly, names=hosts)], routes=[
        Route("/", index),
        Route("/api/start", api_start),
        Route("/api/workspace", api_workspace),
        Route("/api/timeline", api_timeline),
        Route("/api/tick", api_tick),
        Route("/api/crop-geometry", api_crop_geometry),
        Route("/api/insertion", api_insertion),
        Route("/api/file", api_file),
        Route("/api/evaluation", api_evaluation),
        Route("/plot/cycles.svg", plot_cycles),
        Route("/plot/monitor.svg", plot_monitor),
        Route("/plot/phases.svg", plot_phases),
        Route("/plot/training.svg", plot_training),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ])
    app.state.viewer = state
    return app
