"""Does a viewer open on a live run slow the cell? Runs the same seeded `cell run` with and without
`--view` (a headless Chromium following the page the whole run), alternating, and compares the
tick rate (ticks per wall-clock second) and each cycle's time on the cell's clock.

    .venv/bin/python scripts/benchmark_viewer.py --workspace W --recipe configs/components/led.yaml \
        --insertions 20 --repeats 2

W is copied afresh for every run (a configured workspace servoes; an empty one spirals)."""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.cell_process import CellProcess  # noqa: E402


def one_run(workspace: Path, recipe: str, cell: str, insertions: int, seed: int, view: bool, chromium: str,
            extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / "ws"
        if workspace.exists():
            shutil.copytree(workspace, copy, ignore=shutil.ignore_patterns("runs"))
        args = ["run", recipe, "--cell", cell, "--insertions", str(insertions), "--initial-error-mm", "1.0",
                "--seed", str(seed), "--workspace", str(copy), *extra]
        if view:
            args += ["--view", "--view-port", "0"]
        with CellProcess(*args) as run:
            if view:
                from playwright.sync_api import sync_playwright

                with sync_playwright() as playwright:
                    browser = playwright.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
                    page = browser.new_page(viewport={"width": 1400, "height": 1000})
                    page.goto(run.wait_for_url())
                    code = run.wait(timeout_s=1800)
                    shown = page.evaluate("Number(document.querySelector('svg#tree')?.dataset.tickIndex ?? -1)")
                    browser.close()
            else:
                code = run.wait(timeout_s=1800)
                shown = None
            if code != 0:
                raise SystemExit(f"cell run failed ({code}):\n{run.output}")
        [run_dir] = (copy / Path(recipe).stem / "runs").iterdir()
        ticks = [json.loads(line) for line in (run_dir / "snapshots.jsonl").read_text().splitlines()[1:]]
        records = json.loads((run_dir / "summary.json").read_text())["records"]
        wall = ticks[-1]["wall_time_s"] - ticks[0]["wall_time_s"]
        return {
            "view": view, "ticks": len(ticks), "wall_s": round(wall, 3), "ticks_per_s": round(len(ticks) / wall, 2),
            "cycle_times_s": [r["time_s"] for r in records], "page_showed_tick": shown,
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--recipe", default="configs/components/led.yaml")
    parser.add_argument("--cell", default="configs/cells/sim.yaml")
    parser.add_argument("--insertions", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    parser.add_argument("--no-learning", action="store_true", help="spiral search only")
    args = parser.parse_args()
    results = []
    for _ in range(args.repeats):
        for view in (False, True):
            result = one_run(args.workspace, args.recipe, args.cell, args.insertions, args.seed, view, args.chromium,
                             ["--no-learning"] if args.no_learning else [])
            results.append(result)
            print(json.dumps({k: v for k, v in result.items() if k != "cycle_times_s"}), flush=True)
    rate = {view: statistics.mean(r["ticks_per_s"] for r in results if r["view"] == view) for view in (False, True)}
    base = [r["cycle_times_s"] for r in results if not r["view"]]
    viewed = [r["cycle_times_s"] for r in results if r["view"]]

    def differences(a: list, b: list) -> list[float]:
        return [abs(x - y) for x, y in zip(a, b, strict=True) if x is not None and y is not None]

    def mean_time(times: list) -> float:
        return statistics.mean(t for t in times if t is not None)

    print(f"tick rate without the viewer {rate[False]:.2f}/s, with it {rate[True]:.2f}/s "
          f"({100 * (rate[True] / rate[False] - 1):+.1f} %)")
    print("mean insertion time on the cell clock per run (s): without " + ", ".join(f"{mean_time(t):.4f}" for t in base)
          + "; with " + ", ".join(f"{mean_time(t):.4f}" for t in viewed))
    same = differences(base[0], base[-1]) if len(base) > 1 else [0.0]
    across = [d for b, v in zip(base, viewed, strict=True) for d in differences(b, v)]
    print(f"per-cycle difference on the cell clock: two runs without the viewer mean {statistics.mean(same):.4f} s, max "
          f"{max(same):.4f} s; without vs with mean {statistics.mean(across):.4f} s, max {max(across):.4f} s")


if __name__ == "__main__":
    main()
