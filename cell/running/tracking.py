"""The run's experiment tracker, reached through `core.tracking.Tracker` only: the tracking backend
is named here by "module:attribute" and imported when a cell config asks for tracking, so the run
loop never imports an optional extra (or the fleet's modules) itself."""

from __future__ import annotations

import importlib

from core.cell_config import Tracking
from core.tracking import Tracker

TRACKER_FACTORY = "cell.fleet.mlflow_tracking:open_tracker"


def open_tracker(settings: Tracking | None, cell_name: str) -> Tracker | None:
    """The cell config's tracker, or None where it names no tracking URI."""
    if settings is None:
        return None
    module_name, attribute = TRACKER_FACTORY.split(":")
    tracker: Tracker | None = getattr(importlib.import_module(module_name), attribute)(settings, cell_name)
    return tracker
