"""Write the configuration reference (from the pydantic models the YAML files load into) and the CLI
reference (from the `cell` app) into docs/reference/.

    .venv/bin/python scripts/generate_reference.py [--out docs/reference] [--check]

`--check` writes nothing and exits 1 when the files on disk differ from what would be generated.
"""

from __future__ import annotations

import argparse
import enum
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path

import annotated_types
import click
import pydantic
import typer
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined
from typer.cli import get_docs_for_click

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.cli import app as bench_app  # noqa: E402
from cell.cli.main import app  # noqa: E402
from core.board_job import BoardJob  # noqa: E402
from core.cell_config import CellConfig  # noqa: E402
from core.recipe import Recipe  # noqa: E402
from sim.config import SimBackendConfig  # noqa: E402
from ur.config import CameraSource, GenICamSource, URBackendConfig  # noqa: E402

SECTIONS: tuple[tuple[str, str, type[pydantic.BaseModel]], ...] = (
    ("Component recipe", "`configs/components/*.yaml`, millimetres and degrees", Recipe),
    ("Board job", "`configs/boards/*.yaml`; component paths relative to the job file", BoardJob),
    ("Cell config", "`configs/cells/*.yaml`; `extends:` names the files it builds on, its own keys over theirs", CellConfig),
    ("Simulated backend", "`backend:` with `type: sim` (the profiles and tolerance sets set most of it)", SimBackendConfig),
    ("UR backend", "`backend:` with `type: ur`", URBackendConfig),
    ("UR backend: an OpenCV camera", "`backend.cameras.<name>:` (the default `driver`)", CameraSource),
    ("UR backend: a GenICam camera", "`backend.cameras.<name>:` with `driver: genicam` (`ur/genicam.py`)", GenICamSource),
)

_CONSTRAINTS = {annotated_types.Gt: (">", "gt"), annotated_types.Ge: (">=", "ge"), annotated_types.Lt: ("<", "lt"),
                annotated_types.Le: ("<=", "le")}


def _model_in(annotation: object) -> tuple[type[pydantic.BaseModel], str] | None:
    """The model a field holds directly, in a list (`[]`), in a mapping (`.<name>`) or optionally."""
    if isinstance(annotation, type) and issubclass(annotation, pydantic.BaseModel):
        return annotation, ""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _model_in(inner[0]) if len(inner) == 1 else None
    if origin is list and args:
        found = _model_in(args[0])
        return None if found is None else (found[0], "[]" + found[1])
    if origin is dict and len(args) == 2:
        found = _model_in(args[1])
        return None if found is None else (found[0], ".<name>" + found[1])
    return None


def _type_name(annotation: object) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin in (typing.Union, types.UnionType):
        return " \\| ".join(_type_name(a) for a in args)
    if origin is not None:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(_type_name(a) for a in args)}]"
    if annotation is type(None):
        return "null"
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return " \\| ".join(f"`{m.value}`" for m in annotation)
    return getattr(annotation, "__name__", str(annotation))


def _constraints(field: FieldInfo) -> str:
    parts = []
    for item in field.metadata:
        for kind, (symbol, attribute) in _CONSTRAINTS.items():
            if isinstance(item, kind):
                parts.append(f"{symbol} {getattr(item, attribute)}")
        if isinstance(item, annotated_types.MinLen):
            parts.append(f"at least {item.min_length} items")
    return ", ".join(parts)


def _default(field: FieldInfo) -> str:
    if field.default_factory is not None:
        value = field.default_factory()  # type: ignore[call-arg]
    elif field.default is PydanticUndefined:
        return "required"
    else:
        value = field.default
    if isinstance(value, pydantic.BaseModel):
        return "(section)"
    if isinstance(value, enum.Enum):
        value = value.value
    text = repr(value) if not isinstance(value, str) else f'"{value}"'
    return f"`{text}`" if len(text) <= 40 else "(see the model)"


def _rows(model: type[pydantic.BaseModel], prefix: str, seen: tuple[type, ...]) -> Iterator[str]:
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        kind = _type_name(field.annotation)
        nested = _model_in(field.annotation)
        if nested is not None:
            kind = f"{nested[0].__name__}{nested[1]}"
        description = " ".join((field.description or "").split()).replace("|", "\\|")
        yield f"| `{key}` | {kind} | {_constraints(field)} | {_default(field)} | {description} |"
        if nested is not None and nested[0] not in seen:
            yield from _rows(nested[0], f"{key}{nested[1]}.", (*seen, nested[0]))


def configuration_reference() -> str:
    lines = [
        "# Configuration reference",
        "",
        "Generated from the pydantic models by `scripts/generate_reference.py`; do not edit. Every model refuses",
        "unknown keys and non-finite numbers; a bad value is one line naming the file and the field, exit 2.",
        "Comments beside the figures in `configs/cells/profiles/` and `configs/cells/tolerances/` give their sources.",
        "",
    ]
    for title, where, model in SECTIONS:
        lines += [f"## {title}", "", where + ".", "", "| key | type | limits | default | what it is |", "|---|---|---|---|---|"]
        lines += list(_rows(model, "", (model,)))
        lines.append("")
    return "\n".join(lines)


def _app_reference(typer_app: typer.Typer, name: str) -> str:
    command = typer.main.get_command(typer_app)
    with click.Context(command, info_name=name) as context:
        return get_docs_for_click(obj=command, ctx=typer.Context(command, info_name=name, parent=context), name=name).strip()


def cli_reference() -> str:
    header = "<!-- Generated from the `cell` and `cell-bench` apps by scripts/generate_reference.py; do not edit. -->\n\n"
    bench = ("`cell-bench` is the tooling beside the product: the measurements behind the figures in docs/ "
             "(installed with the package; the product never imports it).\n\n")
    return header + _app_reference(app, "cell") + "\n\n" + bench + _app_reference(bench_app, "cell-bench") + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "reference")
    parser.add_argument("--check", action="store_true", help="compare with the files on disk; write nothing")
    args = parser.parse_args(argv)
    generated = {"configuration.md": configuration_reference(), "cli.md": cli_reference()}
    if args.check:
        stale = [name for name, text in generated.items()
                 if not (args.out / name).is_file() or (args.out / name).read_text(encoding="utf-8") != text]
        for name in stale:
            print(f"error: {args.out / name} is out of date: run scripts/generate_reference.py", file=sys.stderr)
        return 1 if stale else 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in generated.items():
        (args.out / name).write_text(text, encoding="utf-8")
        print(args.out / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
