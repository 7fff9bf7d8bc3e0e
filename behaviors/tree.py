"""The cell cycle as a behaviour tree (DESIGN.md, "Behavior tree")."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.composites import Selector, Sequence

from behaviors.frames import RecordFrames
from behaviors.gates import ReportRejected, ServoEnabled
from behaviors.motion import CloseGripper, MoveAboveHole, MoveTo, OpenGripper, fixed, retreat_along
from behaviors.spiral_search import SpiralSearch
from cell.backend import PixelWindow
from cell.plan import CyclePlan
from cell.recipe import Recipe

ServoFactory = Callable[[], list[Behaviour]]


def grasp_from_feeder(recipe: Recipe, plan: CyclePlan) -> Behaviour:
    attempt = Sequence(
        "GraspFromFeeder",
        memory=True,
        children=[
            OpenGripper("OpenGripper"),
            MoveTo("MoveToFeeder", fixed(plan.feeder_approach)),
            MoveTo("DescendToPart", fixed(plan.feeder_pick), fine=True),
            CloseGripper("CloseGripper"),
            MoveTo("LiftFromFeeder", fixed(plan.feeder_approach)),
        ],
    )
    return py_trees.decorators.Retry("GraspWithRetry", attempt, num_failures=recipe.grasp.max_retries + 1)


def servo_branch(recipe: Recipe, servo_leaves: ServoFactory | None) -> Behaviour:
    gated = Sequence(
        "VisualServo?",
        memory=True,
        children=[ServoEnabled("ServoEnabled", recipe.name), *(servo_leaves() if servo_leaves else [])],
    )
    return Selector("Servo", memory=False, children=[gated, py_trees.behaviours.Success("SpiralOnly")])


def reject_part(plan: CyclePlan, safe_height_m: float) -> Behaviour:
    return Sequence(
        "RejectPart",
        memory=True,
        children=[
            MoveTo("RetractFromBoard", retreat_along(plan, safe_height_m)),
            MoveTo("MoveToReject", fixed(plan.reject)),
            OpenGripper("DropInReject"),
            ReportRejected("ReportRejected"),
        ],
    )


def build_cycle_tree(
    recipe: Recipe,
    plan: CyclePlan,
    safe_height_m: float,
    servo_leaves: ServoFactory | None = None,
    frame_windows: Mapping[str, PixelWindow] | None = None,
    frames_directory: Callable[[], Path] | None = None,
) -> Behaviour:
    """One cell cycle: grasp, approach, (servo), spiral search, release; reject on failure."""
    insert_children: list[Behaviour] = [
        MoveAboveHole("MoveAboveHole", plan),
        servo_branch(recipe, servo_leaves),
        SpiralSearch("SpiralSearch", plan, recipe.spiral),
    ]
    if frame_windows is not None and frames_directory is not None:
        frames = RecordFrames("RecordFrames", frame_windows, frames_directory)
        insert_children.append(py_trees.decorators.FailureIsSuccess("FramesOptional", frames))
    insert = Selector(
        "Insert",
        memory=True,
        children=[Sequence("InsertAtHole", memory=True, children=insert_children), reject_part(plan, safe_height_m)],
    )
    release = Sequence(
        "ReleaseAndRetract",
        memory=True,
        children=[OpenGripper("ReleasePart"), MoveTo("Retract", retreat_along(plan, safe_height_m))],
    )
    return Sequence(f"Cycle[{recipe.name}]", memory=True, children=[grasp_from_feeder(recipe, plan), insert, release])
