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
