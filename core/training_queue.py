"""Which component trains next when several want to: a queue the training gates draw from.

A small controller trains one model at a time (two trainings on two cores each take twice as
long, and the cell's own compute slows with them); a machine with more cores or a GPU runs
several. The order is the one that saves the most cell time: the component whose spiral search
costs most per board goes first, because every board it waits costs that search again."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

logger = logging.getLogger(__name__)

CORES_PER_TRAINING = 4


def auto_training_slots(cores: int, cuda: bool) -> int:
    """One training on a small CPU machine; one per CORES_PER_TRAINING cores on a bigger one; two on a GPU."""
    if cuda:
        return 2
    return max(1, cores // CORES_PER_TRAINING)


@dataclass
class TrainingQueue:
    slots: int = 1
    _running: set[str] = field(default_factory=set)
    _waiting: dict[str, int] = field(default_factory=dict)  # component -> when it asked (arrival order)
    _spiral_s: dict[str, list[float]] = field(default_factory=dict)
    _arrivals: int = 0

    def observe_spiral_search(self, component: str, seconds: float) -> None:
        """A spiral-only insertion of `component` took `seconds` on the cell clock."""
        self._spiral_s.setdefault(component, []).append(seconds)

    def spiral_cost_s(self, component: str) -> float:
        times = self._spiral_s.get(component)
        return sum(times) / len(times) if times else 0.0

    def admit(self, component: str) -> bool:
        """`component` is ready to train: True when it may start now (a slot is free and no waiting
        component saves more); otherwise it waits its turn and should ask again on the next tick."""
        if component in self._running:
            return True
        if component not in self._waiting:  # join now, start at the earliest on the next call: every
            self._waiting[component] = self._arrival()  # gate ready in this tick is then in line too
            return False
        if len(self._running) >= self.slots or self.next_in_line() != component:
            return False
        del self._waiting[component]
        self._running.add(component)
        logger.debug("training slot to %s (%d/%d busy)", component, len(self._running), self.slots)
        return True

    def withdraw(self, component: str) -> None:
        """`component` no longer wants to train (say, its dataset became unusable)."""
        self._waiting.pop(component, None)

    def finished(self, component: str) -> None:
        """`component`'s training ended, however it ended: its slot is free."""
        self._running.discard(component)

    def _line(self) -> list[str]:
        """The waiting components, next to start first: costliest spiral search, then first to ask."""
        return sorted(self._waiting, key=lambda name: (-self.spiral_cost_s(name), self._waiting[name]))

    def next_in_line(self) -> str | None:
        line = self._line()
        return line[0] if line else None

    def position(self, component: str) -> int | None:
        """1 for the next to start, None when not waiting."""
        return self._line().index(component) + 1 if component in self._waiting else None

    @property
    def running(self) -> frozenset[str]:
        return frozenset(self._running)

    def _arrival(self) -> int:
        self._arrivals += 1
        return self._arrivals
