"""Keeping the workspace's prior up to date while the cell runs (core/prior.py): a training in its own
process, started between cycles when the prior there is missing or leaves out components that could
teach it, and either a component with no model, short of its own first training, wants one, or a
component went final in this run and every component is configured; it waits its turn in the
training queue behind every component's own training (its spiral search costs nothing)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import IO

from behaviors.context import ServoContext
from cell.running.learning import attach_prior, wants_prior
from core.dataset import DatasetError
from core.prior import load_prior, prior_checkpoint, prior_dir, source_datasets
from core.process import stop_child
from core.servo_state import next_training_at
from core.tracking import Tracker
from core.training_queue import TrainingQueue
from core.workspace import EventLog

logger = logging.getLogger(__name__)

PRIOR_QUEUE_NAME = "_prior"  # in the training queue beside the components (not a component name)
MIN_SOURCES = 2  # with one, nothing estimates its error on a component it never saw


class PriorTraining:
    """One run's upkeep of the prior: `between_cycles()` after every cycle, `stop()` at the end."""

    def __init__(self, workspace_root: Path, contexts: Mapping[str, ServoContext], events: EventLog,
                 tracker: Tracker | None = None) -> None:
        self._root = workspace_root
        self._tracker = tracker
        self._contexts = contexts
        self._events = events
        self._final_at_start = {name for name, context in contexts.items() if context.final}
        self._process: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        self._tried: frozenset[str] | None = None  # the sources of the last training started (not again on the same ones)
        sizes = sorted({context.recipe.servo.crop_size_px for context in contexts.values()})
        self._crop_size_px = sizes[0] if sizes else 128  # a board job of mixed crop sizes keeps the smallest's prior

    @property
    def running(self) -> bool:
        return self._process is not None

    def _queue(self) -> TrainingQueue | None:
        return next((context.training_queue for context in self._contexts.values()), None)

    def _stale_sources(self) -> frozenset[str] | None:
        """The components a new prior would train on, where the prior there does not know them all (None: up to date)."""
        sources = frozenset(source_datasets(self._root, self._crop_size_px))
        try:
            current = load_prior(self._root).current
        except DatasetError:
            current = None
        if len(sources) < MIN_SOURCES or (current is not None and sources <= set(current.components)):
            return None
        return sources

    def _wanted(self) -> bool:
        """A component with no model that is still short of its own first training (a prior trained now
        can still serve it), or one that went final in this run once every component is configured (the
        cell is done learning, and the prior learns what it learnt)."""
        contexts = self._contexts.values()
        if any(wants_prior(context) and context.collected < next_training_at(context.state, context.recipe) for context in contexts):
            return True
        newly_final = {name for name, context in self._contexts.items() if context.final} - self._final_at_start
        return bool(newly_final) and all(context.configured or not context.collection_enabled for context in contexts)

    def between_cycles(self) -> None:
        queue = self._queue()
        if self._process is not None:
            if self._process.poll() is None:
                return
            self._finished(self._process.returncode)
            if queue is not None:
                queue.finished(PRIOR_QUEUE_NAME)
            return
        sources = self._stale_sources() if self._wanted() else None  # reads every source's labels: only when wanted
        if sources is None or sources == self._tried:
            if queue is not None:
                queue.withdraw(PRIOR_QUEUE_NAME)
            return
        if queue is not None and (any(context.trainer.running for context in self._contexts.values())
                                  or not queue.admit(PRIOR_QUEUE_NAME)):
            return
        self._start(sources)

    def _start(self, sources: frozenset[str]) -> None:
        directory = prior_dir(self._root)
        directory.mkdir(parents=True, exist_ok=True)
        self._log = (directory / "training.log").open("wb")
        command = [sys.executable, "-m", "models.prior", "--workspace", str(self._root), "--crop-size-px", str(self._crop_size_px),
                   "--parent-pid", str(os.getpid())]
        self._process = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT)
        self._tried = sources
        self._events.write("prior_training_started", sources=sorted(sources))
        logger.info("prior: training on %s in the background", ", ".join(sorted(sources)))

    def _finished(self, code: int) -> None:
        assert self._log is not None
        self._log.close()
        self._process, self._log = None, None
        if code != 0:
            tail = (prior_dir(self._root) / "training.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-2:]
            message = f"the prior's training exited with code {code}: {' | '.join(tail)}"
            logger.error("%s; components go on without it", message)
            self._events.write("prior_training_failed", message=message)
            return
        current = load_prior(self._root).current
        assert current is not None
        figures = {"version": current.version, "sources": current.components,
                   "loco_rmse_mm": {s.component: s.loco_rmse_mm for s in current.sources}}
        self._events.write("prior_trained", **figures)
        if self._tracker is not None:  # versioned in the registry as any component's model is
            model_dir = prior_checkpoint(self._root, current).parent
            self._tracker.training_finished(PRIOR_QUEUE_NAME, model_dir, sum(s.insertions for s in current.sources))
            self._tracker.switched_on(PRIOR_QUEUE_NAME, model_dir, "prior", f"the prior on {', '.join(current.components)}", figures)
        for context in self._contexts.values():
            if wants_prior(context):
                attach_prior(context, self._root)

    def stop(self) -> None:
        if self._process is None:
            return
        logger.warning("prior: the run ended during its training; it trains again when wanted")
        self._events.write("prior_training_stopped")
        stop_child(self._process)
        if self._log is not None:
            self._log.close()
        self._process, self._log = None, None
