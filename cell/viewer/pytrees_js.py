"""A recorded tick in the snapshot shape of py_trees_js (and so py_trees_ros_viewer): behaviours by
id with status, name, colour, children and data, the visited path, and the blackboard."""

from __future__ import annotations

from typing import Any

# py_trees_js's own palette for composites; leaves grey.
COLOURS = {"selector": "#00FFFF", "sequence": "#FFA500", "parallel": "#FFD700", "decorator": "#DDDDDD", "leaf": "#555555"}


def children_of(structure: list[dict[str, Any]]) -> list[list[int]]:
    """Each node's children, by index, from the pre-order structure with depths."""
    children: list[list[int]] = [[] for _ in structure]
    stack: list[int] = []
    for index, node in enumerate(structure):
        while stack and structure[stack[-1]]["depth"] >= node["depth"]:
            stack.pop()
        if stack:
            children[stack[-1]].append(index)
        stack.append(index)
    return children


def to_pytrees_js(snapshot: dict[str, Any], structure: list[dict[str, Any]]) -> dict[str, Any]:
    """`snapshot` as `RunLog.snapshot()` returns it. Ids are the nodes' pre-order indices + 1 (as
    strings); the visited path is the running path (the nodes RUNNING after this tick, root first),
    or, on the tick that ends a cycle, every node the cycle left other than INVALID."""
    children = children_of(structure)
    written_by: dict[str, dict[str, Any]] = {}
    for key, entry in snapshot.get("blackboard_state", {}).items():
        written_by.setdefault(entry["by"], {})[key] = entry["value"]
    behaviours: dict[str, Any] = {}
    for index, node in enumerate(snapshot["nodes"]):
        data: dict[str, Any] = {"Type": node["type"], "Feedback": node["feedback"]}
        if node["name"] in written_by:
            data["Blackboard"] = written_by[node["name"]]
        behaviours[str(index + 1)] = {
            "id": str(index + 1),
            "status": node["status"],
            "name": node["name"],
            "colour": COLOURS.get(node["kind"], COLOURS["leaf"]),
            "children": [str(child + 1) for child in children[index]],
            "data": data,
        }
    running = [str(i + 1) for i, node in enumerate(snapshot["nodes"]) if node["status"] == "RUNNING"]
    return {
        "timestamp": snapshot["sim_time_s"],
        "visited_path": running or [str(i + 1) for i, node in enumerate(snapshot["nodes"]) if node["status"] != "INVALID"],
        "behaviours": behaviours,
        "blackboard": {"data": {key: entry["value"] for key, entry in snapshot.get("blackboard_state", {}).items()}},
    }
