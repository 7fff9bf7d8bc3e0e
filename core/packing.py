"""Directories as bytes, for jobs that run where the cell's file system is not."""

from __future__ import annotations

import io
import tarfile
from pathlib import Path


def pack_directory(directory: Path, skip: tuple[str, ...] = ()) -> bytes:
    """`directory`'s files as an uncompressed tar (crops are PNG/JPEG already), paths relative to it.
    Top-level entries named in `skip` are left out."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as archive:
        for path in sorted(directory.iterdir()):
            if path.name not in skip:
                archive.add(path, arcname=path.name)
    return buffer.getvalue()


def unpack_directory(data: bytes, directory: Path) -> list[Path]:
    """Unpack what `pack_directory` made into `directory` (created if missing); refuses links and
    paths that would leave it. Returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as archive:
        members = archive.getmembers()
        for member in members:
            if not (member.isfile() or member.isdir()):
                raise ValueError(f"{member.name}: only files and directories are unpacked")
        archive.extractall(directory, members=members, filter="data")
        written = [directory / member.name for member in members if member.isfile()]
    return written


def pack_files(root: Path, relative: list[Path], contents: dict[str, bytes] | None = None) -> bytes:
    """The named files under `root` (paths relative to it, kept as they are) as one tar, and
    `contents` (name: bytes) as files read earlier."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as archive:
        for name, data in (contents or {}).items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            archive.addfile(info, io.BytesIO(data))
        for path in relative:
            archive.add(root / path, arcname=str(path))
    return buffer.getvalue()
