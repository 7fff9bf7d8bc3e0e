"""What a board job's summary says, as a person reads it at the end of a run or in `cell status`."""

from __future__ import annotations

from typing import Any

from cell.running.configuration_cost import cost_lines


def board_line(record: dict[str, Any]) -> str:
    parts = []
    for name, entry in record["components"].items():
        outcome = entry["outcome"]
        if outcome == "inserted":
            parts.append(f"{name} {entry['time_s']:.1f} s{' servo' if entry['servoed'] else ''}")
        else:
            parts.append(f"{name} {outcome.replace('_', ' ')}")
    stopped = f", stopped ({record['stopped']})" if record["stopped"] else ""
    return f"board {record['board']}: {record['time_s']:.1f} s{stopped} | " + ", ".join(parts)


def _fmt(value: float | None, unit: str = " s") -> str:
    return "-" if value is None else f"{value:.1f}{unit}"


STEADY_PHASES = ("return", "grasp", "lift", "transit", "approach", "servo", "insert", "release", "retract")


def steady_cycles(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A component's servoed cycles that inserted and collected nothing: the board job's steady state."""
    return [r for r in records if r["success"] and r["servo_used"] and r.get("phase_s") and r["collected_insertion"] is None]


def steady_split(steady: list[dict[str, Any]]) -> tuple[dict[str, float], float]:
    """The mean of each phase and of the whole cycle over `steady` (not empty), on the cell clock."""
    means = {phase: sum(r["phase_s"].get(phase, 0.0) for r in steady) / len(steady) for phase in STEADY_PHASES}
    return means, sum(r["cycle_time_s"] for r in steady) / len(steady)


def split_lines(components: list[str], records: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Where a servoed cycle's time goes (feeder to feeder, collecting nothing): the mean per phase."""
    rows = []
    for name in components:
        steady = steady_cycles(records.get(name, []))
        if not steady:
            continue
        means, cycle = steady_split(steady)
        rows.append(f"{name:<10} " + " ".join(f"{means[phase]:>8.2f}" for phase in STEADY_PHASES) + f" {cycle:>8.2f} {len(steady):>7}")
    if not rows:
        return []
    header = f"{'servoed':<10} " + " ".join(f"{phase:>8}" for phase in STEADY_PHASES) + f" {'cycle':>8} {'cycles':>7}"
    return ["time split of the servoed cycles that collected nothing (mean s, cell clock):", header, *rows]


def job_report(summary: dict[str, Any], records: dict[str, list[dict[str, Any]]]) -> str:
    """`records`: each component's cycle records (`board_records.job_cycle_records`)."""
    boards = summary.get("board_aggregate") or {}
    lines = [f"job {summary['job']}: boards {summary['first_board']}..{summary['first_board'] + boards.get('boards', 0) - 1} "
             f"of {summary['boards_requested']}, {boards.get('complete_boards', 0)} complete, {boards.get('rejects', 0)} rejects"]
    if boards.get("boards"):
        lines.append(f"board cycle time (cell clock): first {boards['compared_boards']} boards {_fmt(boards['first_boards_mean_time_s'])}, "
                     f"last {boards['compared_boards']} boards {_fmt(boards['last_boards_mean_time_s'])}, "
                     f"mean {_fmt(boards['mean_board_time_s'])}")
    lines.append(f"{'component':<10} {'inserted':>9} {'spiral-only':>12} {'servoed':>9} {'first point':>12} {'servo from board':>17} "
                 f"{'final from board':>17}")
    costs = summary.get("configuration") or {}
    for name in summary.get("components", list(records)):
        records_of = records.get(name, [])
        inserted = [r for r in records_of if r["success"]]
        spiral = [r["time_s"] for r in inserted if not r["servo_used"]]
        servoed = [r for r in inserted if r["servo_used"]]
        first_servo = next((r["board"] for r in records_of if r["servo_used"]), None)
        final_after = (costs.get(name) or {}).get("final_after_cycles")
        final_board = None if final_after is None else next((r["board"] for r in records_of[final_after:] if r["servo_used"]), None)
        hits = sum(1 for r in servoed if r["center_hit"])
        servoed_mean = sum(r["time_s"] for r in servoed) / len(servoed) if servoed else None
        lines.append(
            f"{name:<10} {len(inserted):>4}/{len(records_of):<4} {_fmt(sum(spiral) / len(spiral) if spiral else None):>12} "
            f"{_fmt(servoed_mean):>9} {hits:>5}/{len(servoed):<6} "
            f"{'-' if first_servo is None else first_servo:>17} {'-' if final_board is None else final_board:>17}"
        )
    lines.extend(split_lines(summary.get("components", list(records)), records))
    lines.extend(cost_lines(costs))
    if summary.get("run_dir"):
        lines.append(f"run directory {summary['run_dir']}")
    return "\n".join(lines)
