"""Workspace layout on disk and atomic writes (a crash loses at most the cycle in progress)."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any


def write_json_atomic(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as stream:
            json.dump(data, stream, indent=2)
            stream.write("\n")
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class Workspace:
    """`ROOT/<component>/runs/<run-id>/` holds each run's summary, event log and snapshots."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def component_dir(self, component: str) -> Path:
        return self.root / component

    def new_run_dir(self, component: str, seed: int) -> Path:
        runs = self.component_dir(component) / "runs"
        runs.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for suffix in range(1000):
            candidate = runs / f"{stamp}-seed{seed}" if suffix == 0 else runs / f"{stamp}-seed{seed}-{suffix}"
            try:
                candidate.mkdir()
                return candidate
            except FileExistsError:
                continue
        raise RuntimeError(f"could not create a run directory under {runs}")


class EventLog:
    """Append-only JSON-lines log of what the cell decided and why."""

    def __init__(self, path: Path) -> None:
        self._stream = path.open("a", encoding="utf-8")

    def write(self, event: str, **fields: Any) -> None:
        self._stream.write(json.dumps({"event": event, "wall_time": time.time(), **fields}) + "\n")
        self._stream.flush()

    def close(self) -> None:
        self._stream.close()
