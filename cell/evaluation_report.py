"""evaluation.md (the paper's Table I layout, theirs beside ours) and error_vs_time.png (Fig. 7)."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

from cell.evaluation_summary import PAPER, PAPER_COMPONENTS

MODE_LABELS = {"vs": "vs", "no_vs": "no vs"}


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
        f"`{protocol['cell']}` (hardware profile: {profile}); each trial meets the same world and the same "
        f"sampled error in both modes. Machine: {machine}.",
        "",
        "Mean insertion time in seconds (cell clock, TCP above the hole to inserted; Avg is the mean of the "
        "component means, as in the paper):",
        "",
        header,
        rule,
    ]
    for mode in ("vs", "no_vs"):
        means = [_fmt(report["components"][n][mode]["mean_time_s"]) for n in names]
        lines.append(f"| {profile} {MODE_LABELS[mode]} | " + " | ".join(means) + f" | {_fmt(overall[mode]['mean_of_component_means_s'])} |")
    if all(n in PAPER_COMPONENTS for n in names):
        for mode in ("vs", "no_vs"):
            theirs = [_fmt(PAPER["mean_time_s"][mode][n]) for n in names]
            lines.append(f"| paper {MODE_LABELS[mode]} | " + " | ".join(theirs) + f" | {_fmt(PAPER['mean_time_s'][mode]['avg'])} |")
    lines += ["", f"| | {ours}, vs | {ours}, no vs | paper, vs | paper, no vs |", "|---|---:|---:|---:|---:|"]
    total = PAPER["insertions_per_mode"]
    vs, no_vs = overall["vs"], overall["no_vs"]
    lines += [
        f"| inserted | {vs['successes']}/{vs['insertions']} | {no_vs['successes']}/{no_vs['insertions']} | "
        f"{PAPER['successes']['vs']}/{total} | {PAPER['successes']['no_vs']}/{total} |",
        f"| at the first spiral point | {vs['center_hits']}/{vs['insertions']} | {no_vs['center_hits']}/{no_vs['insertions']} | "
        f"{PAPER['center_hits']['vs']}/{total} | {PAPER['center_hits']['no_vs']}/{total} |",
        f"| mean time (s) | {_fmt(vs['mean_time_s'], 2)} | {_fmt(no_vs['mean_time_s'], 2)} | "
        f"{PAPER['mean_time_s']['vs']['avg']} | {PAPER['mean_time_s']['no_vs']['avg']} |",
        f"| median / max time (s) | {_fmt(vs['median_time_s'], 2)} / {_fmt(vs['max_time_s'], 2)} | "
        f"{_fmt(no_vs['median_time_s'], 2)} / {_fmt(no_vs['max_time_s'], 2)} | | |",
        f"| mean retrospective error (mm) | {_fmt(vs['mean_retrospective_error_mm'], 3)} | "
        f"{_fmt(no_vs['mean_retrospective_error_mm'], 3)} | | |",
        f"| mean residual after servoing, sim truth (mm) | {_fmt(vs['mean_residual_after_servo_mm'], 3)} | | "
        f"{PAPER['mean_residual_after_servo_mm']} (retrospective) | |",
        f"| ratio of mean times, no vs / vs, each on its own cell | {_fmt(overall['ratio_no_vs_to_vs'], 1)} | | "
        f"{PAPER['mean_time_s']['no_vs']['avg'] / PAPER['mean_time_s']['vs']['avg']:.1f} | |",
        f"| pairs on identical errors and grasps | {'yes' if overall['pairs_identical'] else 'NO'} | | | |",
    ]
    split = vs["mean_time_split_s"]
    if split:
        paper_split = PAPER["time_split_vs_s"]
        lines += ["", "Where the time with servoing goes (mean seconds per insertion):", "",
                  "| | capture | inference | robot motion | spiral search | other |", "|---|---:|---:|---:|---:|---:|",
                  f"| {ours} | " + " | ".join(_fmt(split[p], 3) for p in ("capture", "inference", "motion", "spiral_search", "other")) + " |",
                  "| paper | " + " | ".join(str(paper_split[p]) for p in ("capture", "inference", "motion", "spiral_search")) + " | |"]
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
    colours = {"vs": "tab:blue", "no_vs": "tab:orange"}
    figure, axes = plt.subplots(figsize=(6.4, 4.2), dpi=150)
    for index, (name, component) in enumerate(report["components"].items()):
        for mode in ("vs", "no_vs"):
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
    tmp = path.with_name(f".{path.name}.tmp.png")
    figure.savefig(tmp)
    plt.close(figure)
    os.replace(tmp, path)


def write_reports(report: dict[str, Any], out_dir: Path) -> None:
    text = markdown(report, machine_description())
    tmp = out_dir / ".evaluation.md.tmp"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, out_dir / "evaluation.md")
    plot(report, out_dir / "error_vs_time.png")
