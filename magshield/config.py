"""Parameter dataclasses from config mappings and files (TOML / JSON), with errors that name keys.

Every parameter dataclass in the project (``ESKFParams``, ``RandomRoomParams``, ``SynthConfig``,
``TrainConfig``, ``CorrectorConfig``, ``MetricsParams``, ...) loads through :func:`from_mapping`, so
an unknown or misspelt key is always refused the same way, naming the key and the known ones.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, from PyPI
    import tomli as tomllib

__all__ = ["from_mapping", "load_config_file", "parse_config_arg", "tomllib"]

T = TypeVar("T")


def from_mapping(cls: type[T], d: Mapping[str, Any] | None, *, error: type[Exception] = ValueError,
                 what: str | None = None) -> T:
    """Build dataclass ``cls`` from ``d``; an unknown key raises ``error`` naming it.

    ``what`` names the thing in the message (default: the class name).
    """
    if not is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    d = dict(d or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise error(f"{what or cls.__name__}: unknown key(s) {unknown}; known: {sorted(known)}")
    # Plain scalar fields get a value of their type (a "x" or 1.5 where a count is expected is
    # named here, not left to a TypeError deep in the code); the dataclass checks the range.
    for f in fields(cls):
        if f.name in d:
            d[f.name] = _of_type(d[f.name], f.type, f"{what or cls.__name__}: key {f.name!r}",
                                 error)
    return cls(**d)


def _of_type(v: Any, annotation: Any, where: str, error: type[Exception]) -> Any:
    """``v`` checked against a plain ``int`` / ``float`` / ``bool`` / ``str`` annotation."""
    ann = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    is_bool = isinstance(v, bool | np.bool_)
    if ann == "bool":
        if not is_bool:
            raise error(f"{where} = {v!r}: expected true or false")
        return bool(v)
    if ann == "int":
        if (not is_bool and isinstance(v, float | np.floating) and math.isfinite(v)
                and float(v).is_integer()):
            return int(v)
        if is_bool or not isinstance(v, int | np.integer):
            raise error(f"{where} = {v!r}: expected an integer")
        return int(v)
    if ann == "float":
        if is_bool or not isinstance(v, int | float | np.integer | np.floating):
            raise error(f"{where} = {v!r}: expected a number")
        return v
    if ann == "str" and not isinstance(v, str):
        raise error(f"{where} = {v!r}: expected a string")
    return v


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML (``.toml``) or JSON (anything else) file into a dict; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read config ({e.strerror})") from None
    try:
        return tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not valid {path.suffix.lstrip('.') or 'JSON'}: {e}") from None


def parse_config_arg(value: str | None) -> dict[str, Any]:
    """A command-line config argument: inline JSON (``'{"k": 3}'``) or a TOML / JSON file path."""
    if not value:
        return {}
    value = value.strip()
    if value.startswith("{"):
        try:
            return json.loads(value)
        except json.JSONDecodeError as e:
            raise ValueError(f"inline JSON config is not valid: {e}") from None
    if value[:1] in "[\"0123456789-" and not Path(value).exists():
        raise ValueError(f"{value!r}: expected a JSON object ({{\"key\": value, ...}}) or a "
                         ".json / .toml file")
    out = load_config_file(value)
    if not isinstance(out, dict):
        raise ValueError(f"{value}: expected a table of parameters (a JSON object), got "
                         f"{type(out).__name__}")
    return out
