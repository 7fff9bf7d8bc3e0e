"""Errors that reach the user as one clear line instead of a traceback."""

from __future__ import annotations

from pathlib import Path


class CellError(Exception):
    """An error the CLI reports as a single line and exit code 2."""


class ConfigError(CellError):
    """Bad input in a configuration file: names the file and the field."""

    def __init__(self, path: Path | str, field: str | None, message: str) -> None:
        self.path = Path(path)
        self.field = field
        self.message = message
        location = f"{self.path}: {field}" if field else f"{self.path}"
        super().__init__(f"{location}: {message}")


class BackendError(CellError):
    """A backend (robot, gripper, camera, simulator) failed or is misconfigured."""


class FaultLatched(BackendError):
    """A command refused because an earlier fault is latched: `fault`, that fault, is the cause and
    this refusal one of its consequences."""

    def __init__(self, message: str, fault: str) -> None:
        super().__init__(message)
        self.fault = fault


class DiskSpaceError(CellError):
    """Too little free disk to record a run: raised before one starts, or after a cycle."""


class ModelError(CellError):
    """A servoing model cannot be built, loaded or used; the message says what to do."""
