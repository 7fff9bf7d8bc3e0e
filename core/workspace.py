"""Workspace layout on disk and atomic writes (a crash loses at most the cycle in progress)."""

from __future__ import annotations

import fcntl
import json
import logging
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from core.errors import CellError

logger = logging.getLogger(__name__)

WRITER_LOCK = ".writer.lock"


def write_json_atomic(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def write_text_atomic(path: Path, text: str) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """The one way a file a crash could tear is written: `write(tmp)` fills a temporary file beside
    `path` (same suffix), which is synced, renamed over `path`, and the directory synced, so after a
    crash or a power cut `path` is either the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        with open(tmp, "rb+") as stream:
            os.fsync(stream.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


# The workspace's layout: every directory and file name the cell writes, in one place.
JOBS_DIR = "_jobs"  # not a component name: those start with a letter or digit
PRIOR_DIR = "_prior"  # the workspace's prior (core/prior.py); not a component name either
PRIOR_FILE = "prior.json"
RUNS_DIR = "runs"
DATASET_DIR = "dataset"
MODELS_DIR = "models"
SERVO_STATE_FILE = "servo.json"
CONTACT_FILE = "contact.json"  # what the probes showed of the contact (core/probing.py)
SUMMARY_FILE = "summary.json"
EVENTS_FILE = "events.jsonl"
SNAPSHOT_FILE = "snapshots.jsonl"
CROPS_DIR = "crops"
FRAMES_DIR = "frames"
CHECKPOINT_FILE = "model.pt"
METRICS_FILE = "metrics.json"
ONNX_FILE = "model.onnx"
REPORT_FILE = "report.json"


class RunDir:
    """`<component or job>/runs/<run-id>/`: one run's summary, event log, snapshots, crops and frames."""

    def __init__(self, path: Path) -> None:
        self.path = path

    @property
    def summary(self) -> Path:
        return self.path / SUMMARY_FILE

    @property
    def events(self) -> Path:
        return self.path / EVENTS_FILE

    @property
    def snapshots(self) -> Path:
        return self.path / SNAPSHOT_FILE

    @property
    def crops(self) -> Path:
        return self.path / CROPS_DIR

    def frames(self, cycle: int) -> Path:
        return self.path / FRAMES_DIR / f"{cycle:04d}"


class ComponentDir:
    """`<workspace>/<component>/`: its dataset, its models, its servoing state and its runs."""

    def __init__(self, path: Path) -> None:
        self.path = path

    @property
    def dataset(self) -> Path:
        return self.path / DATASET_DIR

    @property
    def models(self) -> Path:
        return self.path / MODELS_DIR

    @property
    def servo_state(self) -> Path:
        return self.path / SERVO_STATE_FILE

    @property
    def contact(self) -> Path:
        return self.path / CONTACT_FILE

    @property
    def runs(self) -> Path:
        return self.path / RUNS_DIR

    @property
    def writer_lock(self) -> Path:
        return self.path / WRITER_LOCK

    def has_data(self) -> bool:
        """Anything a component leaves: its state, data, runs or a writer's lock."""
        return any(path.exists() for path in (self.servo_state, self.dataset, self.runs, self.writer_lock))


class Workspace:
    """`ROOT/<component>/runs/<run-id>/` holds each run's summary, event log and snapshots;
    `ROOT/_jobs/<job>/runs/<run-id>/` each board job's."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def component_dir(self, component: str) -> Path:
        return self.root / component

    def component(self, component: str) -> ComponentDir:
        return ComponentDir(self.component_dir(component))

    def job_dir(self, job: str) -> Path:
        return self.root / JOBS_DIR / job

    def new_run_dir(self, component: str, seed: int) -> Path:
        return _new_run_dir(self.component(component).runs, seed)

    def new_job_run_dir(self, job: str, seed: int) -> Path:
        return _new_run_dir(self.job_dir(job) / RUNS_DIR, seed)


def _new_run_dir(runs: Path, seed: int) -> Path:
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


class WorkspaceBusy(CellError):
    """Another live process is writing this component's data."""


_held: dict[Path, tuple[int, int]] = {}  # this process's writer locks: path -> (fd, depth)


@contextmanager
def component_writer(component_dir: Path, purpose: str) -> Iterator[None]:
    """Be the only process writing `component_dir` (dataset, models, servo.json, runs) while inside.

    An exclusive `flock` on `component_dir/.writer.lock`, which also names its holder (pid, command,
    since when). The kernel releases the lock when its holder exits, however it exits (SIGKILL and
    power loss included), so a lock file left by a dead process is simply free: the next writer takes
    it and says whose it was. Readers (`cell status`, `cell snapshots`) take no lock. Nested use in
    one process is allowed (an evaluation's runs). Needs a local file system (flock over NFS is not
    reliable)."""
    path = (component_dir / WRITER_LOCK).resolve()
    if path in _held:
        fd, depth = _held[path]
        _held[path] = (fd, depth + 1)
        try:
            yield
        finally:
            _held[path] = (fd, _held[path][1] - 1)
        return
    component_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _describe_holder(fd)
        os.close(fd)
        raise WorkspaceBusy(
            f"{component_dir}: {holder} is writing this component; wait for it to end or stop it, then {purpose} again"
        ) from None
    previous = _describe_holder(fd, plain=True)
    if previous:
        logger.info("%s: took over the writer lock left by %s, which has exited", component_dir, previous)
    record = {"pid": os.getpid(), "command": " ".join(["cell", *sys.argv[1:3]]) or purpose, "purpose": purpose,
              "since": time.strftime("%Y-%m-%d %H:%M:%S")}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
    _held[path] = (fd, 1)
    try:
        yield
    finally:
        del _held[path]
        os.ftruncate(fd, 0)
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def current_writer(component_dir: Path) -> str | None:
    """Who is writing the component, for display: the lock file's holder if that process still lives.
    Takes no lock (a reader must never make a writer fail)."""
    try:
        data = json.loads((component_dir / WRITER_LOCK).read_text(encoding="utf-8") or "null")
        pid = int(data["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None  # it died holding it; the kernel has already released the lock
    except PermissionError:
        pass  # alive, another user's
    return f"pid {pid} ({data.get('command')})"


def _describe_holder(fd: int, plain: bool = False) -> str:
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode() or "null")
    except (OSError, ValueError):
        data = None
    if not isinstance(data, dict):
        return "" if plain else "another process"
    return f"pid {data.get('pid')} ({data.get('command')}, since {data.get('since')})"


class EventLog:
    """Append-only JSON-lines log of what the cell decided and why."""

    def __init__(self, path: Path) -> None:
        self._stream = path.open("a", encoding="utf-8")

    def write(self, event: str, **fields: Any) -> None:
        self._stream.write(json.dumps({"event": event, "wall_time": time.time(), **fields}) + "\n")
        self._stream.flush()

    def close(self) -> None:
        self._stream.close()


def read_event_log(path: Path) -> list[dict[str, Any]]:
    """An event log's events; a torn last line (a crash mid-write) is left out."""
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return events
