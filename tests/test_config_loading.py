"""A file that `extends` others: mappings merge key by key, and one tagged `!replace` takes the
place of the bases' mapping under its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.cell_config import load_cell_config
from core.config_loading import read_yaml_with_extends
from core.errors import ConfigError

CELLS = Path(__file__).resolve().parents[1] / "configs" / "cells"


def test_a_mapping_tagged_replace_takes_the_place_of_the_bases_where_an_untagged_one_merges(tmp_path: Path) -> None:
    (tmp_path / "base.yaml").write_text("a: {x: 1, y: 2}\nb: {x: 1, y: 2}\n")
    (tmp_path / "child.yaml").write_text("extends: base.yaml\na: !replace {z: 3}\nb: {z: 3}\n")
    assert read_yaml_with_extends(tmp_path / "child.yaml") == {"a": {"z": 3}, "b": {"x": 1, "y": 2, "z": 3}}


def test_the_shipped_genicam_cell_drops_the_replayed_stills_of_the_cell_it_extends() -> None:
    cell = load_cell_config(CELLS / "ur-genicam.yaml")
    cameras = cell.backend["cameras"]
    assert cameras["cam_left"] == {"driver": "genicam", "device": "GV01", "pixel_format": "Mono8", "exposure_us": 5000.0}
    assert set(cameras["cam_right"]) == {"source"}
    assert cell.backend["robot"] == load_cell_config(CELLS / "ur.yaml").backend["robot"], "the rest still merges"


def test_replace_on_anything_but_a_mapping_is_one_line_naming_the_file(tmp_path: Path) -> None:
    (tmp_path / "base.yaml").write_text("a: {x: 1}\n")
    bad = tmp_path / "child.yaml"
    bad.write_text("extends: base.yaml\na: !replace 3\n")
    with pytest.raises(ConfigError, match=r"child\.yaml: invalid YAML: line 2, column 4: !replace tags a mapping"):
        read_yaml_with_extends(bad)
