"""The refinement benchmark against the real simulator: rows appended to a document's table, and a
checkout's own leaf measured (this one, here)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from benchmarks.cli import REFINEMENT_BEGIN, REFINEMENT_END, app
from tests.conftest import COMPONENTS, SIM_CELL

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_benchmark_measures_each_setting_and_adds_its_rows_to_the_documents_table(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(f"before\n{REFINEMENT_BEGIN}\n{REFINEMENT_END}\nafter\n", encoding="utf-8")
    runner = CliRunner()
    led = str(COMPONENTS / "led.yaml")
    first = runner.invoke(app, ["refinement", led, "--cell", str(SIM_CELL), "--insertions", "2", "--doc", str(doc)])
    assert first.exit_code == 0, first.output
    second = runner.invoke(app, ["refinement", led, "--cell", str(SIM_CELL), "--insertions", "2", "--steps", "2", "--first-steps", "0",
                                 "--checkout", str(ROOT), "--label", "coarse", "--doc", str(doc)])
    assert second.exit_code == 0, second.output
    rows = [line for line in doc.read_text(encoding="utf-8").splitlines() if line.startswith("| led ")]
    assert [row.split("|")[2].strip() for row in rows] == ["the recipe's", "coarse"]
    probes = [float(row.split("|")[8]) for row in rows]
    assert probes[1] < probes[0], "fewer halvings, fewer probes"
    assert all(0 < float(row.split("|")[4]) < 0.1 for row in rows), "an origin inside the clearance"
    assert doc.read_text(encoding="utf-8").startswith("before\n") and doc.read_text(encoding="utf-8").endswith("after\n")
