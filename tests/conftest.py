from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPONENTS = ROOT / "configs" / "components"
SIM_CELL = ROOT / "configs" / "cells" / "sim.yaml"
ALL_COMPONENTS = ("ph", "led", "c1", "dsub", "c2")


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Poll `condition` until it holds or the timeout passes (a condition, never a hopeful sleep)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def deep_update(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_update(merged[key], value)
        else:
            merged[key] = value
    return merged


@pytest.fixture
def write_cell(tmp_path: Path) -> Callable[..., Path]:
    """A copy of the sim cell config with changes, board recipes as absolute paths."""

    def write(changes: dict[str, Any] | None = None, name: str = "cell.yaml") -> Path:
        data = yaml.safe_load(SIM_CELL.read_text())
        data["backend"]["board_recipes"] = [str((SIM_CELL.parent / p).resolve()) for p in data["backend"]["board_recipes"]]
        data = deep_update(data, changes or {})
        path = tmp_path / name
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write


@pytest.fixture
def write_recipe(tmp_path: Path) -> Callable[..., Path]:
    """A copy of a shipped recipe with changes."""

    def write(component: str = "led", changes: dict[str, Any] | None = None, name: str | None = None) -> Path:
        data = yaml.safe_load((COMPONENTS / f"{component}.yaml").read_text())
        data = deep_update(data, changes or {})
        path = tmp_path / (name or f"{component}.yaml")
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    return write
