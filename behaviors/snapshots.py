"""Tree snapshots: statuses, feedback and blackboard changes per tick, as JSON lines."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status

from core.geometry import Pose
from core.retention import open_snapshots, snapshot_files

_RECORDED_ACTIVITIES = {"INITIALISED", "WRITE", "UNSET"}
_STATUS_SYMBOL = {"SUCCESS": "✓", "FAILURE": "✕", "RUNNING": "*", "INVALID": "-"}


def json_value(value: Any) -> Any:
    """A compact JSON-safe rendering of a blackboard value (poses as positions in mm)."""
    if isinstance(value, Pose):
        return {"position_mm": [round(float(v) * 1e3, 4) for v in value.position]}
    if isinstance(value, np.ndarray):
        return [json_value(v) for v in value.tolist()] if value.ndim else json_value(value.item())
    if isinstance(value, float | np.floating):
        f = float(value)
        return round(f, 9) if math.isfinite(f) else str(f)
    if isinstance(value, int | bool | str) or value is None:
        return value
    if isinstance(value, list | tuple):
        return [json_value(v) for v in value]
    if isinstance(value, dict):
        return {str(k): json_value(v) for k, v in value.items()}
    return repr(value)


def _kind(node: Behaviour) -> str:
    if isinstance(node, py_trees.composites.Sequence):
        return "sequence"
    if isinstance(node, py_trees.composites.Selector):
        return "selector"
    if isinstance(node, py_trees.composites.Parallel):
        return "parallel"
    if isinstance(node, py_trees.decorators.Decorator):
        return "decorator"
    return "leaf"


def tree_structure(root: Behaviour) -> list[dict[str, Any]]:
    nodes: list[dict[str, Any]] = []

    def visit(node: Behaviour, depth: int) -> None:
        nodes.append(
            {"name": node.name, "type": type(node).__name__, "kind": _kind(node), "depth": depth,
             "memory": bool(getattr(node, "memory", False))}
        )
        for child in node.children:
            visit(child, depth + 1)

    visit(root, 0)
    return nodes


_STATUS_CODE = {Status.SUCCESS: "S", Status.FAILURE: "F", Status.RUNNING: "R", Status.INVALID: "I"}
_CODE_STATUS = {code: status.value for status, code in _STATUS_CODE.items()}


class SnapshotRecorder:
    """Call `record()` after every tick. On file, the tree's structure is written once and each
    tick stores one status letter per node plus the feedback of nodes that are not INVALID, and
    `components` (what `watch()` returns: each component's learning state) when it has changed."""

    def __init__(
        self, root: Behaviour, stream: IO[str] | None = None, watch: Callable[[], dict[str, Any]] | None = None
    ) -> None:
        self._root = root
        self._stream = stream
        self._watch = watch
        self._watched: dict[str, Any] | None = None
        self._structure = tree_structure(root)
        py_trees.blackboard.Blackboard.enable_activity_stream(maximum_size=10000)
        if stream is not None:
            stream.write(json.dumps({"type": "tree", "nodes": self._structure}) + "\n")
        self.last: dict[str, Any] | None = None

    def rotate(self, stream: IO[str]) -> None:
        """Go on writing into `stream`, a new file that starts with the tree's structure and whose
        first tick carries the learning state whole."""
        self._stream = stream
        self._watched = None
        stream.write(json.dumps({"type": "tree", "nodes": self._structure}) + "\n")

    def stop_writing(self) -> None:
        """Write no further ticks (the records' disk budget is spent); `record()` still returns each."""
        self._stream = None

    def record(
        self, tick: int, cycle: int, sim_time_s: float, wall_time_s: float, extra: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        stream = py_trees.blackboard.Blackboard.activity_stream
        changes = []
        if stream is not None:
            for item in stream.data:
                if item.activity_type in _RECORDED_ACTIVITIES:
                    changes.append(
                        {"key": item.key, "by": item.client_name, "activity": item.activity_type,
                         "value": json_value(item.current_value)}
                    )
            stream.clear()
        behaviours = list(self._root.iterate())
        # iterate() is post-order; the structure is pre-order: index nodes by identity.
        order = {id(node): i for i, node in enumerate(_preorder(self._root))}
        status = ["I"] * len(self._structure)
        feedback: dict[str, str] = {}
        for node in behaviours:
            index = order[id(node)]
            status[index] = _STATUS_CODE[node.status]
            if node.status != Status.INVALID and node.feedback_message:
                feedback[str(index)] = node.feedback_message
        compact = {
            "type": "tick",
            "tick": tick,
            "cycle": cycle,
            "sim_time_s": round(sim_time_s, 6),
            "wall_time_s": round(wall_time_s, 6),
            "root_status": self._root.status.value,
            "status": "".join(status),
            "feedback": feedback,
            "blackboard": changes,
            **(extra or {}),
        }
        if self._watch is not None:
            watched = json_value(self._watch())
            if watched != self._watched:
                compact["components"] = self._watched = watched
        if self._stream is not None:
            self._stream.write(json.dumps(compact) + "\n")
            self._stream.flush()
        self.last = expand(self._structure, compact)
        return self.last


def _preorder(node: Behaviour) -> list[Behaviour]:
    nodes = [node]
    for child in node.children:
        nodes.extend(_preorder(child))
    return nodes


def expand(structure: list[dict[str, Any]], compact: dict[str, Any]) -> dict[str, Any]:
    """A full snapshot (every node with its status and feedback) from a stored tick."""
    nodes = []
    for index, (node, code) in enumerate(zip(structure, compact["status"], strict=True)):
        nodes.append({**node, "status": _CODE_STATUS[code], "feedback": compact["feedback"].get(str(index), "")})
    full = {k: v for k, v in compact.items() if k not in ("status", "feedback", "type")}
    full["nodes"] = nodes
    return full


def load_snapshots(run_dir: Path) -> Iterator[dict[str, Any]]:
    """Every recorded tick, from the snapshots as archived (`core.retention`) and as written."""
    paths = snapshot_files(run_dir)
    if not paths:
        raise FileNotFoundError(f"{run_dir}: no tree snapshots (the run was started with --no-snapshots, or they were dropped)")
    for path in paths:
        yield from _load_snapshot_file(path)


def _load_snapshot_file(path: Path) -> Iterator[dict[str, Any]]:
    structure: list[dict[str, Any]] | None = None
    with open_snapshots(path) as stream:
        for line_number, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                # A run killed mid-write leaves at most a torn last line; say so and stop there.
                raise ValueError(f"{path}: line {line_number} is not valid JSON (run interrupted?)") from None
            if record.get("type") == "tree":
                structure = record["nodes"]
                continue
            if structure is None:
                raise ValueError(f"{path}: line {line_number}: tick recorded before the tree structure")
            yield expand(structure, record)


def is_failure(snapshot: dict[str, Any]) -> bool:
    return snapshot["root_status"] == Status.FAILURE.value


def render_snapshot(snapshot: dict[str, Any]) -> str:
    """The tree as py_trees' unicode_tree draws it, from a recorded snapshot."""
    header = (
        f"tick {snapshot['tick']}  cycle {snapshot['cycle']}  sim {snapshot['sim_time_s']:.3f} s  "
        f"wall {snapshot['wall_time_s']:.3f} s  root {snapshot['root_status']}"
    )
    lines = [header]
    for node in snapshot["nodes"]:
        memory = node.get("memory", True)
        markers = {
            "sequence": "{-}" if memory else "[-]",
            "selector": "{o}" if memory else "[o]",
            "parallel": "/_/",
            "decorator": "-^-",
        }
        marker = markers.get(node["kind"], "-->")
        line = f"{'    ' * node['depth']}{marker} {node['name']} [{_STATUS_SYMBOL.get(node['status'], '?')}]"
        if node["feedback"]:
            line += f" -- {node['feedback']}"
        lines.append(line)
    if "components" in snapshot:
        lines.append(f"components changed: {json.dumps(snapshot['components'])}")
    if "truth" in snapshot:
        lines.append(f"simulator truth: {json.dumps(snapshot['truth'])}")
    if snapshot["blackboard"]:
        lines.append("blackboard changes:")
        for change in snapshot["blackboard"]:
            lines.append(f"    {change['key']} = {json.dumps(change['value'])}  ({change['by']})")
    return "\n".join(lines)
