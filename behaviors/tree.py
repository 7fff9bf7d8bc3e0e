"""The cell cycle as a behaviour tree (DESIGN.md, "Behavior tree")."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.composites import Parallel, Selector, Sequence

from behaviors.collect import CollectData, NeedsData, RefineCenter
from behaviors.collect_in_motion import CollectInMotion
from behaviors.continuous_servo import ContinuousServo
from behaviors.frames import RecordFrames
from behaviors.gates import NoteLearningFailure, ReportRejected, ServoEnabled
from behaviors.monitor import MonitorServo
from behaviors.motion import CloseGripper, MoveAboveHole, MoveTo, OpenGripper, ReinsertPart, fixed, retreat_along
from behaviors.servo import VisualServo
from behaviors.spiral_search import SpiralSearch
from behaviors.training_gate import TrainingGate
from core.backend import PixelWindow
from core.plan import CyclePlan
from core.recipe import Recipe


def grasp_from_feeder(recipe: Recipe, plan: CyclePlan) -> Behaviour:
    attempt = Sequence(
        "GraspFromFeeder",
        memory=True,
        children=[
            OpenGripper("OpenGripper", phase="grasp", width_m=plan.gripper_open_m),
            MoveTo("MoveToFeeder", fixed(plan.feeder_approach), phase="return", joint=plan.transit_in_joint_space,
                   blend_m=plan.blend_m),
            MoveTo("DescendToPart", fixed(plan.feeder_pick), fine=True, phase="grasp", descent=(plan.feeder_approach, plan.fine_zone_m)),
            CloseGripper("CloseGripper"),
            MoveTo("LiftFromFeeder", fixed(plan.feeder_approach), phase="lift", blend_m=plan.blend_m),
        ],
    )
    return py_trees.decorators.Retry("GraspWithRetry", attempt, num_failures=recipe.grasp.max_retries + 1)


def servo_branch(recipe: Recipe, plan: CyclePlan, learning: bool) -> Behaviour:
    children: list[Behaviour] = [ServoEnabled("ServoEnabled")]
    if learning:
        leaf = ContinuousServo if recipe.servo.mode == "continuous" else VisualServo
        children.append(leaf("VisualServo", plan, recipe.servo.n_iters, recipe.servo.max_correction_mm,
                             recipe.insertion_tolerance_mm / 2, recipe.servo.stop_sigmas,
                             recipe.spiral))
    gated = Sequence("VisualServo?", memory=True, children=children)
    return Selector("Servo", memory=False, children=[gated, py_trees.behaviours.Success("SpiralOnly")])


def collect_branch(recipe: Recipe, plan: CyclePlan) -> Behaviour:
    enough = py_trees.decorators.Inverter("HaveEnoughData", NeedsData("NeedsData"))
    collection = recipe.collection
    collect = Sequence(
        "CollectData",
        memory=True,
        children=[
            RefineCenter(
                "RefineCenter", plan, recipe.insertion_tolerance_mm, collection.refine_steps, collection.refine_center,
                collection.refine_first_steps,
            ),
            (CollectInMotion if collection.mode == "in_motion" else CollectData)("CaptureAndLabel", plan),
        ],
    )
    return Selector("Collect", memory=True, children=[enough, collect])


def learn_branch(recipe: Recipe, plan: CyclePlan, safe_height_m: float) -> Behaviour:
    """After a successful insertion: monitor the servoing and collect data. A failure here never
    undoes the insertion: the part goes back into its hole (or, if it will not, to the reject bin)."""
    learning = Sequence("Learning", memory=True, children=[MonitorServo("MonitorServo", plan), collect_branch(recipe, plan)])
    keep = Sequence(
        "KeepInserted",
        memory=True,
        children=[
            NoteLearningFailure("NoteLearningFailure"),
            Selector("PartBackInHole", memory=True, children=[ReinsertPart("ReinsertPart", plan, recipe.spiral.tolerance_mm), reject_part(plan, safe_height_m, "RejectAfterLearning")]),
        ],
    )
    return Selector("Learn", memory=True, children=[learning, keep])


def reject_part(plan: CyclePlan, safe_height_m: float, name: str = "RejectPart") -> Behaviour:
    return Sequence(
        name,
        memory=True,
        children=[
            MoveTo("RetractFromBoard", retreat_along(plan, safe_height_m), phase="reject", blend_m=plan.blend_m),
            MoveTo("MoveToReject", fixed(plan.reject), phase="reject", joint=plan.transit_in_joint_space),
            OpenGripper("DropInReject", phase="reject"),
            ReportRejected("ReportRejected"),
        ],
    )


def build_cycle(
    recipe: Recipe,
    plan: CyclePlan,
    safe_height_m: float,
    learning: bool = True,
    collect: bool = True,
    frame_windows: Mapping[str, PixelWindow] | None = None,
    frames_directory: Callable[[], Path] | None = None,
) -> Behaviour:
    """One cell cycle, `Cycle[<component>]`: grasp, approach, (servo), spiral search, (learn),
    release; reject on failure."""
    insert_children: list[Behaviour] = [
        MoveAboveHole("MoveAboveHole", plan),
        servo_branch(recipe, plan, learning),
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
        children=[OpenGripper("ReleasePart", phase="release", width_m=plan.gripper_open_m), MoveTo("Retract", retreat_along(plan, safe_height_m), phase="retract",
                                                                                               blend_m=plan.blend_m)],
    )
    steps = [grasp_from_feeder(recipe, plan), insert]
    if learning and collect:
        steps.append(learn_branch(recipe, plan, safe_height_m))
    return Sequence(f"Cycle[{recipe.name}]", memory=True, children=[*steps, release])


def build_cycle_tree(
    recipe: Recipe,
    plan: CyclePlan,
    safe_height_m: float,
    learning: bool = True,
    collect: bool = True,
    frame_windows: Mapping[str, PixelWindow] | None = None,
    frames_directory: Callable[[], Path] | None = None,
) -> Behaviour:
    """A one-component run's tree: the cycle, and beside it the training gate.

    With `learning`, leaves need setup(servo=...) and, with `collect` too, the cycle monitors the
    servoing and collects data while the component needs it after each insertion, and the training
    gate runs beside the cycle."""
    cycle = build_cycle(recipe, plan, safe_height_m, learning, collect, frame_windows, frames_directory)
    if not (learning and collect):
        return cycle
    return Parallel(
        f"Cell[{recipe.name}]",
        policy=py_trees.common.ParallelPolicy.SuccessOnSelected([cycle]),
        children=[cycle, TrainingGate("TrainingGate")],
    )
