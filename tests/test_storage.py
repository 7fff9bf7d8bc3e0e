"""The one atomic writer: the old file or the whole new one, synced to disk, never a temporary left."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from core.workspace import write_atomic, write_json_atomic


def test_a_write_is_synced_renamed_and_its_directory_synced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def recording_fsync(fd: int) -> None:
        mode = os.fstat(fd).st_mode
        synced.append("directory" if stat.S_ISDIR(mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    target = tmp_path / "models" / "model.pt"
    write_atomic(target, lambda tmp: tmp.write_bytes(b"weights"))
    assert target.read_bytes() == b"weights"
    assert synced == ["file", "directory"]
    assert [p.name for p in target.parent.iterdir()] == ["model.pt"]


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "servo.json"
    write_json_atomic(target, {"enabled": True})

    def half_then_crash(tmp: Path) -> None:
        tmp.write_text('{"enab', encoding="utf-8")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(target, half_then_crash)
    assert target.read_text(encoding="utf-8") == '{\n  "enabled": true\n}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["servo.json"]


def test_the_temporary_keeps_the_suffix_a_writer_may_infer_a_format_from(tmp_path: Path) -> None:
    seen: list[str] = []
    write_atomic(tmp_path / "error_vs_time.png", lambda tmp: seen.append(tmp.suffix) or tmp.write_bytes(b"png"))
    assert seen == [".png"]


LAYOUT_OWNER = "core/workspace.py"
PRODUCT = ("core", "behaviors", "models", "sim", "ur", "cell", "benchmarks")


def spelled_layout_names(source: str) -> list[str]:
    """Where a source spells the workspace's layout itself: a file name of the layout as a string
    anywhere, or a directory name of it as the right side of a path join (`dir / "runs"`)."""
    import ast

    from core import workspace as layout

    files = {layout.SUMMARY_FILE, layout.EVENTS_FILE, layout.SNAPSHOT_FILE, layout.SERVO_STATE_FILE, layout.METRICS_FILE,
             layout.CHECKPOINT_FILE, layout.ONNX_FILE, layout.REPORT_FILE, layout.WRITER_LOCK, layout.CONTACT_FILE}
    directories = {layout.RUNS_DIR, layout.DATASET_DIR, layout.MODELS_DIR, layout.CROPS_DIR, layout.FRAMES_DIR, layout.JOBS_DIR}
    found = []
    docstrings = {id(node.body[0].value) for node in ast.walk(ast.parse(source))
                  if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef)) and node.body
                  and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            if any(name in node.value.split("/") or node.value.endswith("/" + name) for name in files):
                found.append(f"line {node.lineno}: {node.value!r}")
        if (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and isinstance(node.right, ast.Constant)
                and node.right.value in directories):
            found.append(f"line {node.lineno}: / {node.right.value!r}")
    return found


def test_the_workspace_layout_names_every_path_in_one_place() -> None:
    from tests.conftest import ROOT

    spelled = {
        str(path.relative_to(ROOT)): names
        for package in PRODUCT for path in sorted((ROOT / package).rglob("*.py"))
        if str(path.relative_to(ROOT)) != LAYOUT_OWNER and (names := spelled_layout_names(path.read_text(encoding="utf-8")))
    }
    assert spelled == {}


def test_a_layout_name_spelled_out_is_caught() -> None:
    planted = 'from pathlib import Path\n\ndef f(d: Path) -> Path:\n    """Writes summary.json."""\n    return d / "runs" / "x" / "summary.json"\n'
    assert spelled_layout_names(planted) == ["line 5: 'summary.json'", "line 5: / 'runs'"]
