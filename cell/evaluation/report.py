"""evaluation.md (the paper's Table I layout, theirs beside ours) and error_vs_time.png (Fig. 7)."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

from cell.evaluation.summary import PAPER, PAPER_COMPONENTS
from core.workspace import write_atomic, write_text_atomic

MODE_LABELS = {"vs": "vs", "vs_continuous": "vs, continuous", "vs_stop_and_go": "vs, stop and go", "no_vs": "no vs",
               "paper_vs": "paper's Algorithm 1"}
MODE_ORDER = ("vs", "vs_continuous", "vs_stop_and_go", "paper_vs", "no_vs")
SPLIT_PARTS = ("capture", "inference", "motion", "spiral_search", "other")


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    model = _cpu_model()
    return f"{platform.system()} {platform.machine()}, {model or cpu}, {os.cpu_count()} cores, CPU only"


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        return None
    return None


def _fmt(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _mode_lines(protocol: dict[str, Any]) -> list[str]:
    modes = protocol.get("modes") or {}
    servo_modes = {mode for mode in (protocol.get("servo_mode") or {}).values() if mode}
    lines = []
    for mode in (m for m in MODE_ORDER if m in modes):
        said = modes[mode]
        if mode == "vs" and servo_modes:
            said += f" (here: {', '.join(sorted(servo_modes))})"
        lines.append(f"- {MODE_LABELS[mode]}: {said}")
    return [*lines, ""] if lines else []


def markdown(report: dict[str, Any], machine: str) -> str:
    names = list(report["components"])
    overall = report["overall"]
    protocol = report["protocol"]
    profile = protocol.get("profile") or "unnamed"
    ours = f"ours ({profile})"
    header = "| | " + " | ".join(n.upper() for n in names) + " | Avg |"
    rule = "|---|" + "---:|" * (len(names) + 1)
    lines = [
        "# Evaluation: the paper's Table I and Fig. 7 in simulation",
        "",
        f"{protocol['trials_per_mode']} trials per component and mode, approach errors uniform in a disc of "
        f"{protocol['error_radius_mm']} mm on top of the cell's own errors, seed {protocol['seed']}, cell "
        f"`{protocol['cell']}` (hardware profile: {profile}; tolerance set: {protocol.get('tolerances') or 'unnamed'}); each trial meets the same world and the same "
        f"sampled error in every mode. Machine: {machine}.",
        "",
        *_mode_lines(protocol),
        "Mean insertion time in seconds (cell clock, TCP above the hole to inserted; Avg is the mean of the "
        "component means, as in the paper):",
        "",
        header,
        rule,
    ]
    modes = [mode for mode in MODE_ORDER if mode in overall]
    for mode in modes:
        means = [_fmt(report["components"][n][mode]["mean_time_s"]) for n in names]
        lines.append(f"| {profile} {MODE_LABELS[mode]} | " + " | ".join(means) + f" | {_fmt(overall[mode]['mean_of_component_means_s'])} |")
    if all(n in PAPER_COMPONENTS for n in names):
        for mode in ("vs", "no_vs"):
            theirs = [_fmt(PAPER["mean_time_s"][mode][n]) for n in names]
            lines.append(f"| paper {MODE_LABELS[mode]} | " + " | ".join(theirs) + f" | {_fmt(PAPER['mean_time_s'][mode]['avg'])} |")
    lines += ["", "| | " + " | ".join(f"{ours}, {MODE_LABELS[m]}" for m in modes) + " | paper, vs | paper, no vs |",
              "|---|" + "---:|" * (len(modes) + 2)]
    total = PAPER["insertions_per_mode"]

    def row(label: str, ours_cells: list[str], theirs: tuple[str, str] = ("", "")) -> str:
        return f"| {label} | " + " | ".join(ours_cells) + f" | {theirs[0]} | {theirs[1]} |"

    stats = [overall[m] for m in modes]
    lines += [
        row("inserted", [f"{m['successes']}/{m['insertions']}" for m in stats],
            (f"{PAPER['successes']['vs']}/{total}", f"{PAPER['successes']['no_vs']}/{total}")),
        row("at the first spiral point", [f"{m['center_hits']}/{m['insertions']}" for m in stats],
            (f"{PAPER['center_hits']['vs']}/{total}", f"{PAPER['center_hits']['no_vs']}/{total}")),
        row("mean time (s)", [_fmt(m["mean_time_s"], 2) for m in stats],
            (str(PAPER["mean_time_s"]["vs"]["avg"]), str(PAPER["mean_time_s"]["no_vs"]["avg"]))),
        row("median / max time (s)", [f"{_fmt(m['median_time_s'], 2)} / {_fmt(m['max_time_s'], 2)}" for m in stats]),
        row("mean retrospective error (mm)", [_fmt(m["mean_retrospective_error_mm"], 3) for m in stats]),
        row("mean residual after servoing, sim truth (mm)",
            [_fmt(overall[m]["mean_residual_after_servo_mm"], 3) if m != "no_vs" else "" for m in modes],
            (f"{PAPER['mean_residual_after_servo_mm']} (retrospective)", "")),
        row("ratio of mean times, no vs / vs, each on its own cell",
            [_fmt(overall["ratio_no_vs_to_vs"], 1) if m == "vs" else "" for m in modes],
            (f"{PAPER['mean_time_s']['no_vs']['avg'] / PAPER['mean_time_s']['vs']['avg']:.1f}", "")),
        row("pairs on identical errors and grasps", ["yes" if overall["pairs_identical"] else "NO"] + [""] * (len(modes) - 1)),
    ]
    splits = [(m, overall[m]["mean_time_split_s"]) for m in modes if m != "no_vs" and overall[m]["mean_time_split_s"]]
    if splits:
        paper_split = PAPER["time_split_vs_s"]
        lines += ["", "Where the time with servoing goes (mean seconds per insertion):", "",
                  "| | capture | inference | robot motion | spiral search | other |", "|---|---:|---:|---:|---:|---:|"]
        lines += [f"| {ours}, {MODE_LABELS[m]} | " + " | ".join(_fmt(split[p], 3) for p in SPLIT_PARTS) + " |" for m, split in splits]
        lines.append("| paper | " + " | ".join(str(paper_split[p]) for p in ("capture", "inference", "motion", "spiral_search")) + " | |")
    lines += ["", "Configuration per component (collection on the cell clock, training on the wall clock):", "",
              "| | collected insertions | collection (s) | trainings | training (s) | validation RMSE (mm) | configured in this run |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for name in names:
        c = report["components"][name]["configuration"]
        lines.append(
            f"| {name.upper()} | {c['collected_insertions']} | {_fmt(c['collection_cell_s'])} | {len(c['trainings'])} | "
            f"{_fmt(c['training_wall_s'])} | {_fmt(c['val_rmse_mm'], 4)} | {'yes' if c['configured_now'] else 'no'} |"
        )
    lines += ["", "![insertion time against retrospective initial error](error_vs_time.png)", ""]
    return "\n".join(lines)


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    markers = ["o", "s", "^", "D", "v", "P", "X", "*"]
    colours = {"vs": "tab:blue", "vs_continuous": "tab:purple", "vs_stop_and_go": "tab:purple", "paper_vs": "tab:green", "no_vs": "tab:orange"}
    figure, axes = plt.subplots(figsize=(6.4, 4.2), dpi=150)
    for index, (name, component) in enumerate(report["components"].items()):
        for mode in (m for m in MODE_ORDER if m in component["records"]):
            points = [
                (r["retrospective_error_mm"], r["time_s"]) for r in component["records"][mode]
                if r["success"] and r["retrospective_error_mm"] is not None
            ]
            if not points:
                continue
            x, y = zip(*points, strict=True)
            axes.scatter(x, y, marker=markers[index % len(markers)], s=22, color=colours[mode], alpha=0.8,
                         label=f"{name.upper()} {MODE_LABELS[mode]}")
    axes.set_yscale("log")
    axes.set_xlim(left=0.0)
    axes.set_xlabel("retrospective initial error (mm)")
    axes.set_ylabel("insertion time (s)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=6, ncol=2, loc="upper left")
    figure.tight_layout()
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png"))
    plt.close(figure)


def write_reports(report: dict[str, Any], out_dir: Path) -> None:
    text = markdown(report, machine_description())
    write_text_atomic(out_dir / "evaluation.md", text)
    plot(report, out_dir / "error_vs_time.png")
