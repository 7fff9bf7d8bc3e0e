"""Where each method breaks: every tolerance factor alone at multiples of its published figure (the
others as in the ideal world), and all of them together, for every shipped component, with the
cell's own servoing ("vs": the recipe's servoing, the stop rule, the search budget) and the paper's
Algorithm 1 ("paper_vs": every iteration, the cameras one after the other, the whole spiral), on the
same seeded trials (trial i meets the same world draws and approach error for both methods).

    .venv/bin/python scripts/benchmark_robustness.py --workspace W [--profiles paper modern] \\
        [--trials 4] [--levels 1 2 3] [--out docs]

W must hold a servoing model for every component (configured under the published world:
`cell evaluate` or `cell run` on configs/cells/sim.yaml); the sweep uses those models everywhere.
The contact physics (edge break, buckling) is the published set's in every world: it is the part's
mechanics, not a tolerance. The optics (the lenses' distortion and depth of field, the board's print)
stay as published in every world but their own: the models learnt that picture, and a world without
it would measure the change of picture under every factor (`optics x0` measures it once). Writes OUT/robustness.md, OUT/robustness.png and OUT/robustness.json."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from cell.evaluation.trials import EvaluationOptions, contact_known, mode_run, probe_contact
from cell.running.runner import CycleRunner
from core.cell_config import CellConfig, load_cell_config
from core.config_loading import read_yaml_with_extends
from core.recipe import load_recipe
from core.workspace import Workspace, write_json_atomic
from sim.config import SimBackendConfig
from sim.tolerances import FACTORS, Uncertainty, Vibration, scaled_tolerances

ROOT = Path(__file__).resolve().parents[1]
CELLS = {"paper": ROOT / "configs" / "cells" / "sim.yaml", "modern": ROOT / "configs" / "cells" / "sim-modern.yaml"}
IDEAL = ROOT / "configs" / "cells" / "tolerances" / "ideal.yaml"
COMPONENTS = ("ph", "led", "c1", "dsub", "c2")
METHODS = {"vs": "the cell's servoing", "paper_vs": "the paper's Algorithm 1"}
BASELINE = "baseline"  # every factor ideal but the optics, which stay as published


def worlds(levels: list[float], all_levels: list[float]) -> list[tuple[str, float]]:
    """(factor, level): the ideal world once, each factor alone at each level, then all together."""
    return [("none", 0.0)] + [(factor, level) for factor in FACTORS for level in levels] + [("all", level) for level in all_levels]


def world_cell(cell: CellConfig, cell_path: Path, factor: str, level: float) -> CellConfig:
    settings = SimBackendConfig.model_validate(cell.backend, context={"base_dir": str(cell_path.parent)}).with_tolerances_scaled()
    ideal_backend = read_yaml_with_extends(IDEAL)["backend"]
    assert isinstance(ideal_backend, dict)
    ideal = (Uncertainty.model_validate(ideal_backend["uncertainty"]), Vibration.model_validate(ideal_backend["vibration"]))
    scales = {} if factor == "none" else (dict.fromkeys(FACTORS, level) if factor == "all" else {factor: level})
    uncertainty, vibration = scaled_tolerances((settings.uncertainty, settings.vibration), ideal, scales)
    optics = settings.optics.scaled(scales["optics"]) if "optics" in scales else settings.optics
    backend = {**cell.backend, "uncertainty": uncertainty.model_dump(mode="json"), "vibration": vibration.model_dump(mode="json"),
               "optics": optics.model_dump(mode="json"), "tolerance_scale": 1.0}
    label = BASELINE if factor == "none" else f"{factor} x{level:g}"
    return cell.model_copy(update={"backend": backend, "tolerances": f"sweep: {label}"})


def run_trials(cell: CellConfig, cell_path: Path, workspace: Workspace, component: str, method: str,
               trials: int, seed: int) -> list[dict[str, Any]]:
    recipe_path = ROOT / "configs" / "components" / f"{component}.yaml"
    options = EvaluationOptions(trials=trials, error_radius_mm=1.0, seed=seed, record_snapshots=False)
    recipe = load_recipe(recipe_path)
    if not contact_known(workspace, recipe, cell):
        probe_contact(recipe, recipe_path, cell, cell_path, workspace, options)
    recipe, run_cell, run_options = mode_run(recipe, cell, method, options, 0, trials)
    return CycleRunner(recipe, recipe_path, run_cell, cell_path, workspace, run_options).run().records


def figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    insertable = [r for r in records if r.get("part_insertable") is not False and r["outcome"] != "grasp_failed"]
    uninsertable = [r for r in records if r.get("part_insertable") is False]
    times = [r["time_s"] for r in records if r["success"]]
    residuals = [r["residual_after_servo_mm"] for r in records if r.get("residual_after_servo_mm") is not None]
    rejected = [r["rejected_after_s"] for r in uninsertable if r.get("rejected_after_s") is not None]
    return {
        "trials": len(records),
        "insertable": len(insertable),
        "inserted": sum(r["success"] for r in records),
        "inserted_of_insertable": sum(r["success"] for r in insertable),
        "first_point": sum(r["center_hit"] for r in records),
        "mean_time_s": float(np.mean(times)) if times else None,
        "mean_residual_mm": float(np.mean(residuals)) if residuals else None,
        "uninsertable": len(uninsertable),
        "uninsertable_mean_reject_s": float(np.mean(rejected)) if rejected else None,
        "grasp_failed": sum(r["outcome"] == "grasp_failed" for r in records),
    }


LOSS_KINDS = (  # the failure reason's words -> what lost the part, the most specific first
    ("a look from", "the budget, the pin-to-pin shifts and a look at the aim"),
    ("pin-to-pin shifts", "the budget, the pin-to-pin shifts and the whole spiral"),
    ("within the servoed budget", "the servoed budget"),
    ("spiral search exhausted", "the whole spiral"),
)


def loss_kind(reason: str | None) -> str:
    for words, kind in LOSS_KINDS:
        if reason and words in reason:
            return kind
    return reason.split(":")[0] if reason else "unknown"


def losses(by_component: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Each good part that was not inserted: `<component> trial <i> (<what rejected it>, <approach error>, <residual>)`,
    the errors the simulator's truth (an approach beyond the recipe's search radius is one no search promises to find)."""
    lost = []
    for component in COMPONENTS:
        for record in by_component.get(component, []):
            if record["success"] or record.get("part_insertable") is False or record["outcome"] == "grasp_failed":
                continue
            residual, approach = record.get("residual_after_servo_mm"), record.get("true_initial_error_mm")
            region = record.get("truth_success_region")
            lost.append(f"{component.upper()} trial {record['index'] + 1} ({loss_kind(record.get('failure_reason'))}"
                        + (f", {approach:.2f} mm off at the approach" if approach is not None else "")
                        + (f", {residual:.2f} mm off after servoing" if residual is not None else "")
                        + (f", a success region {region['width_mm']:.3f} x {region['length_mm']:.3f} mm whose nearest point "
                           f"the search started {region['to_region_mm']:.3f} mm from" if region else "") + ")")
    return lost


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return ""
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def write_report(results: dict[str, Any], out: Path, command: str) -> None:
    swept = sorted({c for rows in results["profiles"].values() for row in rows for m in METHODS for c in row.get(f"{m}_components", [])},
                   key=COMPONENTS.index) or list(COMPONENTS)
    lines = [
        "# Robustness: where each method breaks",
        "",
        f"Produced by `{command}` at commit `{results['commit']}` ({results['trials']} trials per component, "
        f"{len(swept)} components ({', '.join(c.upper() for c in swept)}), approach errors uniform in a disc of 1.0 mm, seed {results['seed']}; models configured "
        "under the published tolerance set). Each factor is alone at the given multiple of its published figure "
        "(configs/cells/tolerances/published.yaml) with every other factor as in the ideal world but the optics, "
        "which stay as published (the models learnt that picture; `optics x0` is the flat one), as in the baseline row; `all` scales "
        "every factor together. Columns per method: inserted (of the parts that could go in), first-point hits, "
        "mean insertion time on the cell clock (s), mean residual after servoing against the simulator's truth "
        "(mm), parts that could not go in and the mean cell time until they were rejected (s).",
        "",
    ]
    for profile, rows in results["profiles"].items():
        lines += [f"## Hardware profile: {profile} (`{results['cells'][profile]}`)", "",
                  "| world | " + " | ".join(f"{METHODS[m]}: {c}" for m in METHODS for c in ("inserted", "1st point", "time", "residual", "cannot go in (reject s)")) + " |",
                  "|---|" + "---:|" * (5 * len(METHODS))]
        for row in rows:
            cells = []
            for method in METHODS:
                f = row[method]
                cells += [f"{f['inserted_of_insertable']}/{f['insertable']}", f"{f['first_point']}/{f['trials']}",
                          _fmt(f["mean_time_s"]), _fmt(f["mean_residual_mm"], 3),
                          f"{f['uninsertable']}" + (f" ({_fmt(f['uninsertable_mean_reject_s'], 1)})" if f["uninsertable"] else "")]
            lines.append(f"| {row['world']} | " + " | ".join(cells) + " |")
        lines += ["", "Good parts not inserted (the sim's truth: they could go in), by world and method:", ""]
        lost_any = False
        for row in rows:
            for method in METHODS:
                if row.get(f"{method}_lost"):
                    lost_any = True
                    lines.append(f"- {row['world']}, {METHODS[method]}: " + "; ".join(row[f"{method}_lost"]))
        if not lost_any:
            lines.append("- none")
        lines.append("")
    lines += ["![first-point hit rate and mean insertion time against each factor's multiple](robustness.png)", ""]
    (out / "robustness.md").write_text("\n".join(lines), encoding="utf-8")


def plot(results: dict[str, Any], out: Path) -> None:
    """Per factor, against its multiple: the first-point hit rate (top block) and the mean insertion
    time of the parts that went in (bottom block, log scale), per method and hardware profile."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    swept = {row["factor"] for rows in results["profiles"].values() for row in rows}
    factors = [factor for factor in (*FACTORS, "all") if factor in swept]  # a factor not swept has its baseline only
    columns = min(5, len(factors))
    rows_n = math.ceil(len(factors) / columns)
    figure, axes = plt.subplots(2 * rows_n, columns, figsize=(3.6 * columns, 2.7 * 2 * rows_n), squeeze=False)
    styles = {"paper": "-", "modern": "--"}
    colours = {"vs": "tab:blue", "paper_vs": "tab:orange"}
    for number, factor in enumerate(factors):
        rate_axis = axes[number // columns][number % columns]
        time_axis = axes[rows_n + number // columns][number % columns]
        for profile, rows in results["profiles"].items():
            own = sorted((row for row in rows if row["factor"] == factor), key=lambda row: row["level"])
            # the baseline is every factor at 0 but the optics, at 1: a point of every factor's line but the optics'
            series = own if factor == "optics" else [row for row in rows if row["factor"] == "none"] + own
            levels = [row["level"] for row in series]
            for method in METHODS:
                label = f"{METHODS[method]}, {profile}"
                rate = [row[method]["first_point"] / row[method]["trials"] if row[method]["trials"] else math.nan for row in series]
                rate_axis.plot(levels, rate, styles.get(profile, ":"), color=colours[method], marker="o", label=label)
                times = [row[method]["mean_time_s"] if row[method]["mean_time_s"] is not None else math.nan for row in series]
                time_axis.plot(levels, times, styles.get(profile, ":"), color=colours[method], marker="o", label=label)
        rate_axis.set_title(f"{factor}: first point")
        rate_axis.set_ylim(-0.05, 1.05)
        time_axis.set_title(f"{factor}: mean time")
        time_axis.set_yscale("log")
        for axis in (rate_axis, time_axis):
            axis.set_xlabel("x published")
            axis.grid(alpha=0.3)
    for number in range(len(factors), rows_n * columns):
        axes[number // columns][number % columns].axis("off")
        axes[rows_n + number // columns][number % columns].axis("off")
    axes[0][0].set_ylabel("first-point hit rate")
    axes[rows_n][0].set_ylabel("mean insertion time (s)")
    axes[0][0].legend(fontsize=7, loc="lower left")
    figure.tight_layout()
    figure.savefig(out / "robustness.png", dpi=100)
    plt.close(figure)


KEPT = ("index", "outcome", "success", "part_insertable", "center_hit", "time_s", "attempts",
        "residual_after_servo_mm", "rejected_after_s", "servo_used", "failure_reason", "search_aim_check",
        "true_initial_error_mm", "truth_success_region")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workspace", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=ROOT / "docs")
    parser.add_argument("--profiles", nargs="+", choices=sorted(CELLS), default=["paper", "modern"])
    parser.add_argument("--components", nargs="+", choices=COMPONENTS, default=list(COMPONENTS))
    parser.add_argument("--levels", nargs="+", type=float, default=[1.0, 2.0, 3.0], help="each factor alone at these multiples")
    parser.add_argument("--all-levels", nargs="+", type=float, default=[1.0, 2.0, 3.0], help="every factor together at these")
    parser.add_argument("--factors", nargs="+", choices=list(FACTORS), default=list(FACTORS), help="the factors swept alone")
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report-only", action="store_true", help="write the report from OUT's stored trials, run none")
    args = parser.parse_args()
    workspace = Workspace(args.workspace)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "robustness-trials.json"  # every trial's figures, by profile, world, method and component: a rerun adds to it
    trials: dict[str, Any] = json.loads(store.read_text()) if store.is_file() else {}
    for profile in [] if args.report_only else args.profiles:
        cell_path = CELLS[profile]
        cell = load_cell_config(cell_path)
        for factor, level in worlds(args.levels, args.all_levels):
            if factor not in (*args.factors, "none", "all"):
                continue
            world = world_cell(cell, cell_path, factor, level)
            name = BASELINE if factor == "none" else f"{factor} x{level:g}"
            started = time.monotonic()
            for method in METHODS:
                for component in args.components:
                    slot = trials.setdefault(profile, {}).setdefault(name, {"factor": factor, "level": level}).setdefault(method, {})
                    if len(slot.get(component, [])) >= args.trials:
                        continue
                    records = run_trials(world, cell_path, workspace, component, method, args.trials, args.seed)
                    slot[component] = [{key: record.get(key) for key in KEPT} for record in records]
                    write_json_atomic(store, trials)
            print(f"{profile} {name}: {time.monotonic() - started:.0f} s", flush=True)
    results: dict[str, Any] = {"commit": commit, "seed": args.seed, "trials": args.trials, "profiles": {},
                               "cells": {p: str(CELLS[p].relative_to(ROOT)) for p in trials}}

    def world_order(item: tuple[str, dict[str, Any]]) -> tuple[int, float]:
        factor = item[1]["factor"]
        rank = 0 if factor == "none" else (1 + list(FACTORS).index(factor) if factor in FACTORS else len(FACTORS) + 1)
        return rank, item[1]["level"]

    for profile, by_world in trials.items():
        rows = []
        for name, entry in sorted(by_world.items(), key=world_order):
            row: dict[str, Any] = {"world": name, "factor": entry["factor"], "level": entry["level"]}
            for method in METHODS:
                records = [record for component in COMPONENTS for record in entry.get(method, {}).get(component, [])]
                row[method] = figures(records)
                row[f"{method}_lost"] = losses(entry.get(method, {}))
                row[f"{method}_components"] = sorted(entry.get(method, {}))
            rows.append(row)
        results["profiles"][profile] = rows
    write_json_atomic(args.out / "robustness.json", results)
    command = ("python scripts/benchmark_robustness.py --workspace W --profiles " + " ".join(args.profiles)
               + f" --trials {args.trials} --levels " + " ".join(f"{v:g}" for v in args.levels)
               + " --all-levels " + " ".join(f"{v:g}" for v in args.all_levels)
               + ("" if args.factors == list(FACTORS) else " --factors " + " ".join(args.factors))
               + ("" if args.components == list(COMPONENTS) else " --components " + " ".join(args.components)))
    write_report(results, args.out, command)
    plot(results, args.out)


if __name__ == "__main__":
    main()
