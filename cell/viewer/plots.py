"""The plots the viewer shows, drawn by matplotlib (SVG) from a run's records and a model's metrics."""

from __future__ import annotations

import io
import threading
from dataclasses import dataclass
from typing import Any

_LOCK = threading.Lock()  # matplotlib's font cache and text layout are not meant for concurrent figures
SPIRAL, SERVO, FAILED = "tab:orange", "tab:blue", "tab:red"


def _figure(rows: int, height_per_row: float = 1.7) -> Any:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7.5, 0.6 + height_per_row * rows), dpi=100)
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return figure, axes


def _svg(figure: Any) -> bytes:
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="svg")
    return buffer.getvalue()


def _message(text: str) -> bytes:
    with _LOCK:
        figure, axes = _figure(1, 1.0)
        axes[0].axis("off")
        axes[0].text(0.5, 0.5, text, ha="center", va="center")
        return _svg(figure)


def cycles_plot(records: list[dict[str, Any]]) -> bytes:
    """Per cycle: insertion time (log; spiral-only, servoed and failed marked), spiral attempts,
    whether the first point went in, and the residual after servoing where the sim knows it."""
    if not records:
        return _message("no finished cycles yet")
    with _LOCK:
        figure, (time_ax, attempts_ax, hit_ax, residual_ax) = _figure(4)
        for label, colour, chosen in (
            ("spiral only", SPIRAL, [r for r in records if r.get("success") and not r.get("servo_used")]),
            ("servoed", SERVO, [r for r in records if r.get("success") and r.get("servo_used")]),
        ):
            time_ax.scatter([r["index"] for r in chosen], [r["time_s"] for r in chosen], s=14, color=colour, label=label)
            attempts_ax.scatter([r["index"] for r in chosen], [r["attempts"] for r in chosen], s=14, color=colour)
        failed = [r["index"] for r in records if not r.get("success")]
        for axis in (time_ax, attempts_ax):
            for index in failed:
                axis.axvline(index, color=FAILED, alpha=0.5, lw=1)
        if failed:
            time_ax.plot([], [], color=FAILED, label="failed cycle")
        if any(r.get("time_s") for r in records):
            time_ax.set_yscale("log")
        time_ax.set_ylabel("insertion (s)")
        time_ax.legend(fontsize=7, loc="upper right")
        attempts_ax.set_ylabel("attempts")
        servoed = [r for r in records if r.get("servo_used")]
        hit_ax.scatter([r["index"] for r in servoed], [1 if r.get("center_hit") else 0 for r in servoed], s=14, color=SERVO)
        hit_ax.set_yticks([0, 1], ["missed", "hit"])
        hit_ax.set_ylim(-0.5, 1.5)
        hit_ax.set_ylabel("first point")
        known = [r for r in records if r.get("residual_after_servo_mm") is not None]
        residual_ax.scatter([r["index"] for r in known], [r["residual_after_servo_mm"] for r in known], s=14, color=SERVO)
        residual_ax.set_ylabel("residual (mm)\n(sim truth)")
        if not known:
            residual_ax.text(0.5, 0.5, "no simulator truth in this run", transform=residual_ax.transAxes, ha="center")
        residual_ax.set_xlabel("cycle")
        for axis in (time_ax, attempts_ax, hit_ax, residual_ax):
            axis.grid(True, alpha=0.3)
        return _svg(figure)


PHASE_COLOURS = {
    "return": "tab:gray", "grasp": "tab:brown", "lift": "tab:pink", "transit": "tab:olive", "approach": "tab:cyan",
    "servo": "tab:blue", "insert": "tab:orange", "collect": "tab:purple", "record": "tab:green",
    "release": "gold", "retract": "darkkhaki", "reject": "tab:red",
}
GANTT_ROWS = 40


@dataclass(frozen=True)
class GanttBar:
    phase: str
    start_s: float  # from the row's start
    duration_s: float
    component: str | None = None


def gantt_rows(records: list[dict[str, Any]]) -> list[tuple[str, list[GanttBar]]]:
    """One row per cycle (a run of one component) or per board (a board job: its components' cycles
    one after the other), each bar's start measured from the row's first; records without a time
    split are left out."""
    timed = [r for r in records if r.get("phases")]
    rows: dict[str, list[tuple[str | None, dict[str, Any]]]] = {}
    for record in timed:
        label = f"board {record['board']}" if "board" in record else f"cycle {record['index']}"
        rows.setdefault(label, []).extend((record.get("component"), span) for span in record["phases"])
    result = []
    for label, spans in rows.items():
        origin = min(float(span["start_s"]) for _, span in spans)
        result.append((label, [GanttBar(span["phase"], float(span["start_s"]) - origin, float(span["duration_s"]), component)
                               for component, span in spans]))
    return result


def phases_plot(records: list[dict[str, Any]]) -> bytes:
    """The time split as a Gantt chart: per cycle (or per board), each phase's bar on the cell clock."""
    rows = gantt_rows(records)
    if not rows:
        return _message("no cycle with a time split yet")
    shown = rows[-GANTT_ROWS:]
    with _LOCK:  # matplotlib imported under the lock too: a first import from two request threads at once half-loads it
        from matplotlib.patches import Patch

        figure, (axis,) = _figure(1, 0.6 + 0.22 * len(shown))
        used: dict[str, None] = {}
        for row, (_, bars) in enumerate(shown):
            for bar in bars:
                used[bar.phase] = None
                axis.barh(row, bar.duration_s, left=bar.start_s, height=0.7, color=PHASE_COLOURS.get(bar.phase, "black"))
            components = [(bar.component, bar.start_s) for bar in bars if bar.component is not None]
            for index, (component, start) in enumerate(components):
                if index == 0 or component != components[index - 1][0]:
                    axis.axvline(start, ymin=(row + 0.1) / len(shown), ymax=(row + 0.9) / len(shown), color="black", lw=0.8)
                    axis.text(start, row - 0.42, f" {component}", fontsize=6, va="bottom")
        axis.set_yticks(range(len(shown)), [label for label, _ in shown], fontsize=7)
        axis.invert_yaxis()
        axis.set_xlabel("cell clock from the row's start (s)")
        title = "time split per board" if shown[0][0].startswith("board") else "time split per cycle"
        axis.set_title(title + (f" (the last {len(shown)} of {len(rows)})" if len(rows) > len(shown) else ""), fontsize=9)
        handles = [Patch(color=PHASE_COLOURS.get(phase, "black"), label=phase) for phase in used]
        axis.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        axis.grid(True, axis="x", alpha=0.3)
        return _svg(figure)


def monitor_plot(records: list[dict[str, Any]]) -> bytes:
    """The drift monitor's two figures per cycle against their limits."""
    watched = [r for r in records if r.get("monitor")]
    if not watched:
        return _message("the drift monitor has not reported in this run (servoing with a final model)")
    with _LOCK:
        figure, (rate_ax, offset_ax) = _figure(2)
        index = [r["index"] for r in watched]
        rate_ax.plot(index, [r["monitor"]["first_point_rate"] for r in watched], "o-", ms=3, label="first-point rate")
        rate_ax.plot(index, [r["monitor"]["min_first_point_rate"] for r in watched], "--", color=FAILED, label="limit")
        rate_ax.set_ylabel("first-point rate")
        rate_ax.set_ylim(-0.05, 1.05)
        offset_ax.plot(index, [r["monitor"]["mean_offset_mm"] for r in watched], "o-", ms=3, label="mean offset")
        offset_ax.plot(index, [r["monitor"]["max_mean_offset_mm"] for r in watched], "--", color=FAILED, label="limit")
        offset_ax.set_ylabel("mean offset (mm)")
        offset_ax.set_xlabel("cycle")
        for axis in (rate_ax, offset_ax):
            axis.grid(True, alpha=0.3)
            axis.legend(fontsize=7, loc="best")
        for record in watched:
            if record["monitor"].get("drift"):
                for axis in (rate_ax, offset_ax):
                    axis.axvline(record["index"], color=FAILED, lw=2, alpha=0.6)
        return _svg(figure)


def training_plot(metrics: dict[str, Any], thresholds_mm: dict[str, float]) -> bytes:
    """A model's error per epoch in mm (training and held-out), with the gate's thresholds."""
    history = metrics.get("history") or []
    if not history:
        return _message("this model's metrics have no per-epoch history")
    with _LOCK:
        figure, (axis,) = _figure(1, 3.0)
        to_mm = [entry["val_rmse_mm"] / entry["val_rmse_y"] for entry in history if entry.get("val_rmse_y")]
        members = sorted({int(entry.get("member", 0)) for entry in history})
        for member in members:  # an ensemble's networks, each its own curve
            entries = [entry for entry in history if int(entry.get("member", 0)) == member]
            suffix = f" (network {member + 1})" if len(members) > 1 else ""
            epochs = [entry["epoch"] for entry in entries]
            axis.plot(epochs, [entry["val_rmse_mm"] for entry in entries], "o-", ms=3, label=f"held-out RMSE{suffix}")
            if to_mm:
                axis.plot(epochs, [entry["train_rmse_y"] * to_mm[0] for entry in entries], "-", alpha=0.7,
                          label=f"training RMSE{suffix}")
        if len(members) > 1:
            axis.axhline(metrics["val_rmse_mm"], ls=":", color="black", label=f"ensemble held out {metrics['val_rmse_mm']:.3f} mm")
        for name, value in thresholds_mm.items():
            axis.axhline(value, ls="--", color=FAILED if name == "final" else "tab:gray", label=f"gate: {name} {value:g} mm")
        axis.set_yscale("log")
        axis.set_xlabel("epoch")
        axis.set_ylabel("RMSE (mm)")
        axis.set_title(f"{metrics.get('architecture', '?')} {metrics.get('input_px', '?')} px, "
                       f"{metrics.get('train_crops', '?')} crops, best epoch {metrics.get('best_epoch', '?')}", fontsize=9)
        axis.grid(True, which="both", alpha=0.3)
        axis.legend(fontsize=7)
        return _svg(figure)
