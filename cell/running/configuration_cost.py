"""What configuring a component cost in a run: the cycles it took on the cell clock until its model
was final, and the trainings on the wall clock, read back from the run's event log."""

from __future__ import annotations

from typing import Any

JUDGED = ("servo_enabled", "servo_provisional", "model_kept", "more_data_requested", "training_failed", "model_rejected",
          "model_extended", "model_not_extended")


def configuration_costs(events: list[dict[str, Any]], component: str | None = None) -> dict[str, dict[str, Any]]:
    """Per component that trained in this run. `cycles_cell_s`: every cycle's cell-clock time from
    the first until the cycle that collected the last insertion the final model trained on (the
    whole run's cycles if it never went final); `collection_cell_s`: what the collecting ones spent
    besides the insertion itself (grasp and transport, centre refinement, sampling, re-insertion); `training_wall_s`: each
    training from its start to the gate's verdict; `total_s` = cycles + training, the figure the
    docs/learning.md compares (an upper bound: the cell inserts while it trains). A one-component run's cycle
    events name no component: they are `component`'s."""
    costs: dict[str, dict[str, Any]] = {}
    started: dict[str, float] = {}
    for event in events:
        name, kind = event.get("component", component), event.get("event")
        if name is None:
            continue
        entry = costs.setdefault(name, {"cycles": [], "trainings": [], "provisional_at": None, "final_at": None})
        if kind == "cycle_finished":
            entry["cycles"].append(event)
        elif kind == "servo_confirmed" and entry["final_at"] is None:  # the provisional model in use, final by its servoed insertions
            entry["final_at"] = {"cycles": len(entry["cycles"]), "insertions": event.get("insertions")}
        elif kind == "training_started":
            started[name] = float(event["wall_time"])
        elif kind in JUDGED and name in started:
            entry["trainings"].append({"insertions": event.get("insertions"), "verdict": kind,
                                       "wall_s": float(event["wall_time"]) - started.pop(name)})
            cycles = len(entry["cycles"])
            if kind == "servo_provisional" and entry["provisional_at"] is None:
                entry["provisional_at"] = cycles
            if kind == "servo_enabled" and entry["final_at"] is None:
                entry["final_at"] = {"cycles": cycles, "insertions": event.get("insertions")}
    return {name: _summarise(entry) for name, entry in costs.items() if entry["trainings"]}


def _summarise(entry: dict[str, Any]) -> dict[str, Any]:
    cycles, final = entry["cycles"], entry["final_at"]
    if final is not None and final["insertions"] is not None:
        last = next((i for i, c in enumerate(cycles) if c.get("collected_insertion") == final["insertions"] - 1), len(cycles) - 1)
        counted = cycles[: last + 1]
    else:
        counted = cycles
    trainings = list(entry["trainings"])
    if final is not None:
        until = next((i for i, t in enumerate(trainings) if t["verdict"] == "servo_enabled"), len(trainings) - 1)
        trainings = trainings[: until + 1]
    cycles_s = sum(float(c.get("cycle_time_s") or 0.0) for c in counted)
    collection_s = sum(float(c.get("cycle_time_s") or 0.0) - float(c.get("time_s") or 0.0)
                       for c in counted if c.get("collected_insertion") is not None)
    training_s = sum(t["wall_s"] for t in trainings)
    return {
        "final": final is not None,
        "cycles": len(counted),
        "spiral_only_cycles": sum(1 for c in counted if not c.get("servo_used")),
        "provisional_after_cycles": entry["provisional_at"],
        "final_after_cycles": None if final is None else final["cycles"],
        "cycles_cell_s": round(cycles_s, 1),
        "collection_cell_s": round(collection_s, 1),
        "trainings": len(trainings),
        "training_wall_s": round(training_s, 1),
        "total_s": round(cycles_s + training_s, 1),
    }


def cost_lines(costs: dict[str, dict[str, Any]]) -> list[str]:
    """The configuration table as a person reads it at the end of a run (cycles counted from 1; a
    model switched on after cycle N first serves a cycle started after it)."""
    if not costs:
        return []
    lines = [f"{'configuring':<11} {'cycles':>6} {'cell clock':>10} {'collecting':>10} {'training':>9} {'total':>7}  "
             f"{'provisional after':>17} {'final after':>11}"]
    for name, cost in costs.items():
        provisional, final = cost["provisional_after_cycles"], cost["final_after_cycles"]
        lines.append(
            f"{name:<11} {cost['cycles']:>6} {cost['cycles_cell_s'] / 60:>8.1f} m {cost['collection_cell_s'] / 60:>8.1f} m "
            f"{cost['training_wall_s'] / 60:>7.1f} m {cost['total_s'] / 60:>5.1f} m  "
            f"{'-' if provisional is None else f'cycle {provisional}':>17} {'-' if final is None else f'cycle {final}':>11}"
        )
    return lines
