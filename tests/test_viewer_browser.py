"""The viewer's page in a real browser: headless Chromium (Debian's package) driven by Playwright."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from benchmarks.cell_process import CellProcess
from core.workspace import METRICS_FILE
from tests.conftest import COMPONENTS, SIM_CELL

CHROMIUM = os.environ.get("SERVOCELL_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
if CHROMIUM is None:
    pytest.skip("no Chromium here: scripts/install.sh installs Debian's chromium package", allow_module_level=True)

STATUS = {"S": "SUCCESS", "F": "FAILURE", "R": "RUNNING", "I": "INVALID"}


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield launched
        launched.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    opened = context.new_page()
    errors: list[str] = []
    opened.on("pageerror", lambda error: errors.append(str(error)))
    yield opened
    context.close()
    assert not errors, f"the page raised: {errors}"


def ticks_of(run_dir: Path) -> list[dict[str, Any]]:
    lines = [json.loads(line) for line in (run_dir / "snapshots.jsonl").read_text().splitlines()]
    return [line for line in lines if line["type"] == "tick"]


def wait_for_tick(page: Any, index: int) -> None:
    page.wait_for_function(f"document.querySelector('svg#tree')?.dataset.tickIndex === '{index}'", timeout=15_000)


def shown_statuses(page: Any) -> list[str]:
    pairs = page.eval_on_selector_all("svg#tree g.node", "nodes => nodes.map(n => [Number(n.dataset.index), n.dataset.status])")
    return [status for _, status in sorted(pairs)]


def test_a_recorded_runs_page_shows_the_tree_steps_jumps_to_failures_and_opens_crops(
    page: Any, viewer_run: Path, tmp_path: Path
) -> None:
    ticks = ticks_of(viewer_run)
    records = json.loads((viewer_run / "summary.json").read_text())["records"]
    servoed = next(r for r in records if r["servo_used"])
    failed = next(r for r in records if not r["success"])
    in_servo = [i for i, t in enumerate(ticks) if t["cycle"] == servoed["index"]]
    index = in_servo[len(in_servo) // 2]
    run = f"led/runs/{viewer_run.name}"
    with CellProcess("view", str(viewer_run), "--port", "0") as server:
        url = server.wait_for_url()
        page.goto(f"{url}#/run?run={run}&i={index}")
        wait_for_tick(page, index)
        assert shown_statuses(page) == [STATUS[c] for c in ticks[index]["status"]]
        running = page.eval_on_selector_all("svg#tree path.link.running", "paths => paths.length")
        assert running == ticks[index]["status"].count("R") - 1, "the running path: one highlighted link per running child"
        page.screenshot(path=str(tmp_path / "tree.png"))

        page.click("#step-next")
        wait_for_tick(page, index + 1)
        assert shown_statuses(page) == [STATUS[c] for c in ticks[index + 1]["status"]]
        assert f"tick {ticks[index + 1]['tick']} " in page.inner_text("#tick-info")

        page.click("svg#tree g.node[data-name='VisualServo']")
        assert page.inner_text("#detail-name") == "VisualServo"
        assert page.inner_text("#detail-status") == STATUS[ticks[index + 1]["status"][
            next(i for i, n in enumerate(json.loads((viewer_run / "snapshots.jsonl").read_text().splitlines()[0])["nodes"])
                 if n["name"] == "VisualServo")]]

        page.click("#step-first")
        wait_for_tick(page, 0)
        page.click("#next-failure")
        failed_at = next(i for i, t in enumerate(ticks) if t["cycle"] == failed["index"] and t["root_status"] == "FAILURE")
        wait_for_tick(page, failed_at)
        assert page.get_attribute("svg#tree g.node[data-index='0']", "data-status") == "FAILURE"
        page.click("#tab-cameras")
        page.wait_for_selector("p.failure")
        assert failed["failure_reason"] in page.inner_text("p.failure")

        finished = page.eval_on_selector_all("#events option", "options => options.filter(o => o.textContent.startsWith('run_finished'))[0].value")
        page.select_option("#events", value=finished)
        wait_for_tick(page, len(ticks) - 1)

        page.goto(f"{url}#/run?run={run}&i={in_servo[-1]}&tab=cameras")
        page.reload()
        wait_for_tick(page, in_servo[-1])
        page.wait_for_function(f"document.querySelectorAll('.iteration').length === {len(servoed['servo_iterations'])}")
        page.wait_for_function("[...document.querySelectorAll('img.crop-image')].every(i => i.complete && i.naturalWidth > 0)")
        sizes = page.eval_on_selector_all("img.crop-image", "imgs => imgs.map(i => [i.naturalWidth, i.naturalHeight])")
        assert sizes == [[64, 64]] * (2 * len(servoed["servo_iterations"]))
        first = servoed["servo_iterations"][0]
        caption = page.inner_text(".iteration[data-iteration='1'] figure.crop figcaption")
        assert f"q = {first['q_mm']['cam_left']:.4f} mm" in caption
        arrow_end = page.eval_on_selector(".iteration[data-iteration='1'] figure.crop svg line", "l => [l.x2.baseVal.value, l.y2.baseVal.value]")
        assert arrow_end == [32.0, 32.0], "the predicted correction ends at the nominal hole, the crop's centre"


@pytest.mark.slow
def test_a_live_runs_page_follows_the_run_while_it_goes_on(page: Any, tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    with CellProcess("run", str(COMPONENTS / "led.yaml"), "--cell", str(SIM_CELL), "--insertions", "16", "--initial-error-mm", "1.0",
                     "--no-learning", "--workspace", str(workspace), "--view", "--view-port", "0") as run:
        url = run.wait_for_url()
        page.goto(url)
        index = "Number(document.querySelector('svg#tree')?.dataset.tickIndex ?? -1)"
        page.wait_for_function(f"{index} >= 1", timeout=30_000)
        first = page.evaluate(index)
        page.wait_for_function(f"{index} > {first}", timeout=30_000)
        second = page.evaluate(index)
        assert run.wait(timeout_s=120) == 0, run.output
        [run_dir] = (workspace / "led" / "runs").iterdir()
        total = len(ticks_of(run_dir))
        assert first < second and first < total - 1, "the page showed ticks while the run was still ticking"
        # the page learns that the run ended either from its last poll (the summary says finished) or
        # from the next one failing (the run's viewer stopped serving first): both are the end of a run
        page.wait_for_function("/^(disconnected|finished)/.test(document.getElementById('live-badge').textContent)",
                               timeout=60_000)
        assert page.evaluate(index) >= second, "what the page showed stays when the run's viewer stops"


def test_the_workspace_page_lists_the_components_servo_state_models_and_runs(page: Any, viewer_run: Path) -> None:
    workspace = viewer_run.parents[2]
    state = json.loads((workspace / "led" / "servo.json").read_text())
    # the trained models: a training the run stopped at its end leaves a directory with no metrics
    models = sorted(p.parent.name for p in (workspace / "led" / "models").glob(f"*/{METRICS_FILE}"))
    assert models, "the fixture trained the LED"
    with CellProcess("view", str(workspace), "--port", "0") as server:
        page.goto(server.wait_for_url())
        page.wait_for_selector("tr[data-component='led']")
        assert page.inner_text("tr[data-component='led'] td.servo-state") == f"on ({state['stage']})"
        assert page.eval_on_selector_all("a.model-link", "links => links.map(a => a.textContent)") == models
        assert page.eval_on_selector_all("a.run-link", "links => links.map(a => a.textContent)") == [viewer_run.name]
        page.click("a.model-link >> nth=-1")
        page.wait_for_function("document.querySelector('#training img')?.complete && document.querySelector('#training img').naturalWidth > 0")
        page.click("a.run-link")
        page.wait_for_selector("svg#tree g.node")
        assert page.inner_text("#title") == f"run led/runs/{viewer_run.name}"


def test_the_plots_tab_draws_each_cycles_time_split_as_a_gantt_chart(page: Any, viewer_run: Path) -> None:
    records = json.loads((viewer_run / "summary.json").read_text())["records"]
    timed = [r for r in records if r["phases"]]
    assert timed and any(r["servo_used"] for r in timed), "the recorded run's cycles carry their time split, servoed ones too"
    run = f"led/runs/{viewer_run.name}"
    with CellProcess("view", str(viewer_run), "--port", "0") as server:
        url = server.wait_for_url()
        page.goto(f"{url}#/run?run={run}&i=0&tab=plots")
        page.wait_for_selector("svg#tree g.node")
        page.click("#tab-plots")
        page.wait_for_function("document.querySelector('#plot-phases')?.complete && document.querySelector('#plot-phases').naturalWidth > 0")
        drawn = page.evaluate("fetch(document.querySelector('#plot-phases').src).then(r => r.text())")
    for record in timed:
        assert f"cycle {record['index']}" in drawn
    for phase in {span["phase"] for r in timed for span in r["phases"]}:
        assert phase in drawn, f"the legend names {phase}"
