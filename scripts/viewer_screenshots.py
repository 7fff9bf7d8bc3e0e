"""Screenshots of each viewer page for docs/viewer/, taken in headless Chromium from real data.

    .venv/bin/python scripts/viewer_screenshots.py RUN_DIR [--evaluation EVAL_DIR] [--out docs/viewer]

RUN_DIR: a run inside a workspace (`<workspace>/<component>/runs/<run>`), best one that collected,
servoed and had a failed cycle."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.cell_process import CellProcess  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--evaluation", type=Path)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "viewer")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    run_dir = args.run_dir.resolve()
    run = f"{run_dir.parent.parent.name}/runs/{run_dir.name}"
    ticks = [json.loads(line) for line in (run_dir / "snapshots.jsonl").read_text().splitlines()[1:]]
    records = json.loads((run_dir / "summary.json").read_text())["records"]
    servoed = next(r for r in records if r["servo_used"] and len(r["servo_iterations"]) > 1)
    servo_tick = max(i for i, t in enumerate(ticks) if t["cycle"] == servoed["index"])
    collected = next((r for r in records if r["collected_insertion"] is not None), None)
    args.out.mkdir(parents=True, exist_ok=True)
    with CellProcess("view", str(run_dir.parent.parent.parent), "--port", "0") as server, sync_playwright() as playwright:
        url = server.wait_for_url()
        browser = playwright.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})

        def shot(name: str, full: bool = False) -> None:
            page.wait_for_timeout(800)
            page.screenshot(path=str(args.out / name), full_page=full)
            print(args.out / name)

        page.goto(url + "#/")
        page.wait_for_selector("a.model-link")
        page.click("a.model-link >> nth=-1")
        page.wait_for_selector("#training img")
        shot("workspace.png")
        in_servo = [i for i, t in enumerate(ticks) if t["cycle"] == servoed["index"]]
        page.goto(f"{url}#/run?run={run}&i={in_servo[len(in_servo) // 2]}&tab=cameras")
        page.reload()
        page.wait_for_selector("svg#tree g.node")
        page.click("svg#tree g.node[data-name='VisualServo']")
        shot("run-tree.png")
        page.goto(f"{url}#/run?run={run}&i={servo_tick}&tab=cameras")
        page.reload()
        page.wait_for_selector(".iteration img.crop-image")
        page.evaluate("document.getElementById('panel').scrollIntoView()")
        shot("servo-crops.png")
        if collected is not None:
            tick = max(i for i, t in enumerate(ticks) if t["cycle"] == collected["index"])
            page.goto(f"{url}#/run?run={run}&i={tick}&tab=cameras")
            page.reload()
            page.wait_for_selector("#collected-strip img")
            page.evaluate("document.getElementById('panel').scrollIntoView()")
            shot("collected-insertion.png")
        if any(not r["success"] for r in records):
            page.goto(f"{url}#/run?run={run}&i=0&tab=cameras")
            page.reload()
            page.wait_for_selector("svg#tree g.node")
            page.click("#next-failure")
            page.wait_for_selector("p.failure")
            shot("failed-cycle.png")
        page.goto(f"{url}#/run?run={run}&i={servo_tick}&tab=plots")
        page.reload()
        page.wait_for_selector("#plot-cycles")
        page.wait_for_timeout(1500)
        page.evaluate("document.getElementById('panel').scrollIntoView()")
        shot("plots.png")
        browser.close()
    if args.evaluation is not None:
        with CellProcess("view", str(args.evaluation), "--port", "0") as server, sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=args.chromium, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(server.wait_for_url())
            page.wait_for_selector("#fig7")
            shot("evaluation.png")
            browser.close()


if __name__ == "__main__":
    main()
