"""Leaves that run backend jobs off the tick thread and poll them (update never blocks).

A leaf writes its work as a generator, `steps()`: each `yield job` hands one job to the backend
worker and resumes with the job's result once it has finished; `return Status.X` ends the leaf.
Phases are straight-line code, a job that raises fails the leaf with its reason, and a leaf that
is preempted stops its motion and closes the generator once the running job is done (so its
`finally` and `except` blocks run after the backend has let go of whatever the job used).

A leaf with a `phase` (grasp, transit, servo, ...) notes every job it runs on the cell clock, from
its start to its end (also when it fails), in the cycle's `keys.PHASES`: the cycle's time split."""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import py_trees
from py_trees.common import Access, Status

from behaviors import keys
from core.backend import CellBackend
from core.backend_worker import BackendWorker
from core.errors import FaultLatched

logger = logging.getLogger(__name__)

Job = Callable[[CellBackend], Any]
Steps = Generator[Job, Any, Status]


@dataclass
class PhaseSpan:
    """One job of a timed leaf on the cell clock (`ended_s` None until it has ended)."""

    phase: str
    leaf: str
    started_s: float | None = None
    ended_s: float | None = None

    def timed(self, job: Job) -> Job:
        def run(backend: CellBackend) -> Any:
            self.started_s = backend.now()
            try:
                return job(backend)
            finally:
                self.ended_s = backend.now()

        return run

    def entry(self) -> dict[str, Any] | None:
        if self.started_s is None or self.ended_s is None:
            return None
        return {"phase": self.phase, "leaf": self.leaf, "start_s": round(self.started_s, 4),
                "duration_s": round(self.ended_s - self.started_s, 4)}


class BackendAction(py_trees.behaviour.Behaviour):
    """Subclasses give `steps()`, or for a single job `job()` (runs on the backend thread) and
    `finish(result)` (on the tick). `phase` (or the class's) names the part of the cycle its jobs'
    time belongs to; a leaf may change `self.phase` between its steps."""

    running_message = "in progress"
    default_phase: str | None = None

    def __init__(self, name: str, phase: str | None = None) -> None:
        super().__init__(name)
        self.phase = phase if phase is not None else self.default_phase
        self._worker: BackendWorker | None = None
        self._steps: Steps | None = None
        self._future: Future[Any] | None = None
        self._span: PhaseSpan | None = None
        self._spans: list[dict[str, Any]] = []
        self._outcome: Status | None = None
        self.blackboard = self.attach_blackboard_client(name=name)
        self.blackboard.register_key(keys.FAILURE_REASON, access=Access.WRITE)
        self.blackboard.register_key(keys.FAILURE_FOLLOW_UPS, access=Access.WRITE)
        self.blackboard.register_key(keys.PHASES, access=Access.WRITE)

    def setup(self, **kwargs: Any) -> None:
        worker = kwargs.get("worker")
        if not isinstance(worker, BackendWorker):
            raise RuntimeError(f"{self.name}: setup() needs worker=BackendWorker(...)")
        self._worker = worker

    def steps(self) -> Steps:
        result = yield self.job()
        return self.finish(result)

    def job(self) -> Job:
        raise NotImplementedError(f"{type(self).__name__} gives neither steps() nor job()")

    def finish(self, result: Any) -> Status:
        self.feedback_message = "done"
        return Status.SUCCESS

    def initialise(self) -> None:
        if self._worker is None:
            raise RuntimeError(f"{self.name}: setup() was not called")
        self.feedback_message = self.running_message
        self._outcome = None
        self._spans = []
        self._steps = self.steps()
        steps = self._steps
        self._advance(lambda: next(steps))

    def _advance(self, resume: Callable[[], Job]) -> None:
        """Run the generator to its next job (submitted) or to its end (the outcome)."""
        assert self._worker is not None
        try:
            job = resume()
        except StopIteration as stop:
            self._steps, self._future = None, None
            self._outcome = stop.value if isinstance(stop.value, Status) else Status.SUCCESS
            return
        except Exception as exc:  # the leaf's own code failed (say, a file it writes): the leaf fails with why
            logger.error("%s failed: %s", self.name, exc, exc_info=exc)
            self._steps, self._future = None, None
            self.fail(f"{self.name}: {type(exc).__name__}: {exc}")
            self._outcome = Status.FAILURE
            return
        if self.phase is not None:
            self._span = PhaseSpan(self.phase, self.name)
            job = self._span.timed(job)
        self._future = self._worker.submit(job)

    def _note_span(self) -> None:
        """After the job has ended (the future is done): its span into this leaf's time split."""
        span, self._span = self._span, None
        entry = None if span is None else span.entry()
        if entry is None:
            return
        last = self._spans[-1] if self._spans else None
        if last is not None and last["phase"] == entry["phase"]:
            # the leaf's next job in the same phase (a search's next attempt): one span, its gaps included
            self._spans[-1] = {**last, "duration_s": round(entry["start_s"] + entry["duration_s"] - last["start_s"], 4)}
        else:
            self._spans.append(entry)

    def _publish_spans(self) -> None:
        """Once, when the leaf stops: its spans join the cycle's (the tree's snapshots record each write)."""
        spans, self._spans = self._spans, []
        if spans:
            earlier = self.blackboard.get(keys.PHASES) if self.blackboard.exists(keys.PHASES) else None
            self.blackboard.set(keys.PHASES, [*(earlier or []), *spans])

    def update(self) -> Status:
        if self._outcome is not None:
            return self._outcome
        if self._future is None or self._steps is None:
            self.fail(f"{self.name}: no job was started (was setup() called?)")
            return Status.FAILURE
        if not self._future.done():
            return Status.RUNNING
        future, steps = self._future, self._steps
        self._future = None
        self._note_span()
        try:
            result = future.result()
        except Exception as exc:  # the backend's error becomes this leaf's failure, with its reason
            logger.error("%s failed: %s", self.name, exc)
            logger.debug("%s: traceback", self.name, exc_info=exc)
            self._steps = None
            steps.close()
            reason = f"{self.name}: {type(exc).__name__}: {exc}"
            if isinstance(exc, FaultLatched):
                self.follow_from(exc.fault, reason)
            else:
                self.fail(reason)
            return Status.FAILURE
        self._advance(lambda: steps.send(result))
        return self._outcome if self._outcome is not None else Status.RUNNING

    def fail(self, reason: str) -> None:
        self.feedback_message = reason
        self.blackboard.set(keys.FAILURE_REASON, reason)

    def follow_from(self, fault: str, refusal: str) -> None:
        """A command refused because `fault` is latched: the cycle's cause stays the failure that met
        the fault (or, where none did, the fault itself), and this refusal is kept after it."""
        self.feedback_message = refusal
        cause = self.blackboard.get(keys.FAILURE_REASON)
        if cause is None or fault not in cause:
            cause = fault
        self.blackboard.set(keys.FAILURE_REASON, cause)
        self.blackboard.set(keys.FAILURE_FOLLOW_UPS, [*(self.blackboard.get(keys.FAILURE_FOLLOW_UPS) or []), refusal])

    def terminate(self, new_status: Status) -> None:
        steps, future = self._steps, self._future
        self._steps, self._future, self._span = None, None, None  # a preempted job's time is not the cycle's split
        self._publish_spans()
        if steps is None:
            return
        if future is not None and not future.done():
            future.cancel()
            if self._worker is not None:
                self._worker.backend.stop()
            future.add_done_callback(lambda _: steps.close())
        else:
            steps.close()
