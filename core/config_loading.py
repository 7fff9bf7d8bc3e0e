"""Load a YAML file into a pydantic model, turning every failure into a ConfigError."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import pydantic
import yaml

from core.errors import ConfigError

ModelT = TypeVar("ModelT", bound=pydantic.BaseModel)


class Replacing(dict[str, object]):
    """A mapping tagged `!replace` in YAML: in a file that `extends` others it takes the place of the
    bases' mapping under its key instead of merging into it key by key (a real cell's cameras
    that share no setting with the replayed stills of the cell it extends)."""


class _Loader(yaml.SafeLoader):
    pass


def _replacing(loader: yaml.SafeLoader, node: yaml.Node) -> Replacing:
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(None, None, "!replace tags a mapping", node.start_mark)
    return Replacing(loader.construct_mapping(node, deep=True))


_Loader.add_constructor("!replace", _replacing)


class StrictModel(pydantic.BaseModel):
    """Base of every YAML-backed model: unknown keys are errors, values are immutable, and every
    number is finite (NaN and infinity are refused wherever they appear)."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def read_yaml_mapping(path: Path) -> dict[str, object]:
    if not path.exists():
        raise ConfigError(path, None, "file not found")
    if not path.is_file():
        raise ConfigError(path, None, "not a file")
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_Loader)  # a SafeLoader that knows one tag more
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(path, None, f"invalid YAML: {where}{problem}") from None
    except UnicodeDecodeError:
        raise ConfigError(path, None, "not a UTF-8 text file") from None
    if not isinstance(data, dict):
        raise ConfigError(path, None, "expected a mapping of fields at the top level")
    return data


def deep_merge(base: dict[str, object], changes: dict[str, object]) -> dict[str, object]:
    """`changes` over `base`: mappings merge key by key (but a `Replacing` one), anything else is replaced."""
    merged = dict(base)
    for key, value in changes.items():
        old = merged.get(key)
        if isinstance(value, Replacing):
            merged[key] = dict(value)
        else:
            merged[key] = deep_merge(old, value) if isinstance(value, dict) and isinstance(old, dict) else value  # type: ignore[arg-type]
    return merged


def read_yaml_with_extends(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, object]:
    """A YAML mapping whose optional `extends` (a path or a list of paths, relative to the file) names
    files it builds on: their mappings are merged in order, then this file's own keys over them."""
    resolved = path.resolve()
    if resolved in seen:
        raise ConfigError(path, "extends", f"extends itself through {' -> '.join(str(p) for p in seen)}")
    data = read_yaml_mapping(path)
    bases = data.pop("extends", None)
    if bases is None:
        return data
    names = bases if isinstance(bases, list) else [bases]
    merged: dict[str, object] = {}
    for name in names:
        if not isinstance(name, str):
            raise ConfigError(path, "extends", f"expected a file name or a list of them, got {name!r}")
        merged = deep_merge(merged, read_yaml_with_extends(path.parent / name, (*seen, resolved)))
    return deep_merge(merged, data)


def format_location(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + item)
    return "".join(parts)


def validation_error_to_config_error(path: Path, exc: pydantic.ValidationError) -> ConfigError:
    first = exc.errors()[0]
    loc = tuple(item for item in first["loc"] if not (isinstance(item, str) and item.startswith("function-")))
    message = first["msg"]
    if first["type"] == "extra_forbidden":
        message = "unknown field (check the spelling; see the shipped configs for the known fields)"
    elif first["type"] == "missing":
        message = "required field is missing"
    message = message.removeprefix("Value error, ")
    extra = len(exc.errors()) - 1
    if extra:
        message += f" (and {extra} more problem{'s' if extra > 1 else ''})"
    return ConfigError(path, format_location(loc) or None, message)


def load_model(
    path: Path, model: type[ModelT], context: dict[str, object] | None = None, extends: bool = False
) -> ModelT:
    data = read_yaml_with_extends(path) if extends else read_yaml_mapping(path)
    try:
        return model.model_validate(data, context=context)
    except pydantic.ValidationError as exc:
        raise validation_error_to_config_error(path, exc) from None
