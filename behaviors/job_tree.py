"""A board job as one tree (DESIGN.md, "Behavior tree"): per board, every component in turn with
its own cycle subtree, servo decision and collection need; beside the board, every component's
training gate, drawing from one training queue.

    Job[<job>]                     parallel: done when the board is
    ├── Board[<job>]               sequence over the components, in job order
    │   ├── Place[ph]              selector: already on the board, or insert it
    │   │   ├── AlreadyOnBoard[ph]
    │   │   └── Populate[ph]       (FailureIsSuccess when a failed component is skipped)
    │   │       ├── StartCycleClock[ph]
    │   │       └── Cycle[ph]      the one-component cycle, keys under /ph/
    │   └── ...
    └── Learning                   parallel, never finishes
        ├── TrainingGate[ph]
        └── ..."""

from __future__ import annotations

from collections.abc import Sequence as SequenceOf
from dataclasses import dataclass, field

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.composites import Parallel, Selector, Sequence

from behaviors.board import AlreadyOnBoard, StartCycleClock
from behaviors.scoping import scope_to_component
from behaviors.training_gate import TrainingGate
from behaviors.tree import build_cycle
from core.plan import CyclePlan
from core.recipe import Recipe

FAILURE_POLICIES = ("skip", "stop_board", "stop_job")


@dataclass(frozen=True)
class JobComponent:
    recipe: Recipe
    plan: CyclePlan


@dataclass
class JobTree:
    root: Behaviour
    board: Behaviour
    places: dict[str, Behaviour] = field(default_factory=dict)  # component -> its Place[...] subtree
    gates: dict[str, Behaviour] = field(default_factory=dict)  # component -> its TrainingGate[...]
    cycles: dict[str, Behaviour] = field(default_factory=dict)  # component -> its Cycle[...]

    def component_subtrees(self, component: str) -> list[Behaviour]:
        """What a component's setup(servo=...) goes to: its place on the board and its gate."""
        return [self.places[component], *([self.gates[component]] if component in self.gates else [])]


def build_job_tree(
    job: str, components: SequenceOf[JobComponent], safe_height_m: float, on_failure: str,
    learning: bool = True, collect: bool = True,
) -> JobTree:
    if on_failure not in FAILURE_POLICIES:
        raise ValueError(f"on_failure must be one of {FAILURE_POLICIES}, not {on_failure!r}")
    places: dict[str, Behaviour] = {}
    gates: dict[str, Behaviour] = {}
    cycles: dict[str, Behaviour] = {}
    for component in components:
        name = component.recipe.name
        cycle = cycles[name] = build_cycle(component.recipe, component.plan, safe_height_m, learning, collect)
        insert: Behaviour = Sequence(f"Populate[{name}]", memory=True, children=[StartCycleClock(f"StartCycleClock[{name}]"), cycle])
        if on_failure == "skip":
            insert = py_trees.decorators.FailureIsSuccess(f"SkipIfFailed[{name}]", insert)
        place = Selector(f"Place[{name}]", memory=True, children=[AlreadyOnBoard(f"AlreadyOnBoard[{name}]"), insert])
        places[name] = scope_to_component(place, name)
        if learning and collect:
            gates[name] = scope_to_component(TrainingGate(f"TrainingGate[{name}]"), name)
    board = Sequence(f"Board[{job}]", memory=True, children=list(places.values()))
    if not gates:
        return JobTree(board, board, places, gates, cycles)
    learning_branch = Parallel(
        "Learning", policy=py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=False), children=list(gates.values())
    )
    root = Parallel(
        f"Job[{job}]", policy=py_trees.common.ParallelPolicy.SuccessOnSelected([board]), children=[board, learning_branch]
    )
    return JobTree(root, board, places, gates, cycles)
