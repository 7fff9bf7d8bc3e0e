"""The generated references in docs/reference/ say what the models and the CLI are now."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

from tests.conftest import load_script

ROOT = Path(__file__).resolve().parents[1]


def _generator() -> ModuleType:
    return load_script("generate_reference")


def test_the_committed_references_are_what_the_code_generates() -> None:
    assert _generator().main(["--check"]) == 0


def test_the_check_fails_on_a_reference_that_is_out_of_date(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    generator = _generator()
    assert generator.main(["--out", str(tmp_path)]) == 0
    (tmp_path / "configuration.md").write_text("stale\n", encoding="utf-8")
    assert generator.main(["--check", "--out", str(tmp_path)]) == 1
    assert f"{tmp_path / 'configuration.md'} is out of date" in capsys.readouterr().err


def test_every_recipe_key_appears_in_the_reference() -> None:
    text = (ROOT / "docs" / "reference" / "configuration.md").read_text(encoding="utf-8")
    from core.recipe import Recipe

    for name in Recipe.model_fields:
        assert f"| `{name}` |" in text, name
    assert "| `training.rmse_threshold_mm` | float | > 0 | `0.05` |" in text


def test_every_relative_link_in_the_readme_and_docs_resolves() -> None:
    import re

    pages = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            if not (page.parent / target.split("#")[0]).exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert len(pages) > 10
    assert broken == []


def test_the_readme_stays_a_short_page() -> None:
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 250
