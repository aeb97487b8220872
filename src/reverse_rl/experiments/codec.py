"""Configs as plain JSON data and back, every value type-checked on the way in.

:func:`to_dict` writes nested configs as tables; :func:`from_dict` reads them back
over a base (or the defaults), refusing a wrong key or value with a
:class:`~reverse_rl.errors.UsageError` that names the option as the command line
spells it (:func:`option_name`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal

from reverse_rl.errors import UsageError
from reverse_rl.world import WORLD
from reverse_rl.world import option as option_name

__all__ = ["WORLD", "from_dict", "option_name", "to_dict"]


def to_dict(config: Any) -> dict[str, Any]:
    """A config as plain JSON data: nested configs as dicts, tuples as lists."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = to_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, float) and not math.isfinite(value):
            value = str(value)  # JSON has no inf or nan; from_dict reads them back
        out[f.name] = value
    return out


def from_dict(cls: type, data: Mapping[str, Any], base: Any = None, prefix: str = "") -> Any:
    """A ``cls`` from :func:`to_dict`-shaped data, every value type-checked.

    Keys missing from ``data`` keep ``base``'s values (or the defaults when
    ``base`` is None). A wrong key or value raises :class:`UsageError` naming
    the option.
    """
    if not isinstance(data, Mapping):
        where = option_name(prefix.rstrip(".")) if prefix else "config"
        raise UsageError(f"{where}: expected a table of options, got {data!r}")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise UsageError(f"unknown option {option_name(prefix + unknown[0])}")
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            values[f.name] = _value(hints[f.name], data[f.name], prefix + f.name, base)
        elif base is not None:
            values[f.name] = getattr(base, f.name)
        elif f.default is not dataclasses.MISSING:
            values[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            values[f.name] = f.default_factory()
        else:
            raise UsageError(f"{option_name(prefix + f.name)}: a value is required")
    return cls(**values)


_EXPECTED = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _value(annotation: Any, value: Any, dotted: str, base: Any) -> Any:
    """``value`` as the type ``annotation``, or :class:`UsageError` naming the option."""
    where = option_name(dotted)
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (annotation,) = [a for a in args if a is not type(None)]
        args = typing.get_args(annotation)
    if value is None:
        raise UsageError(f"{where}: a value is required, got null")
    if dataclasses.is_dataclass(annotation):
        inner = getattr(base, dotted.rsplit(".", 1)[-1]) if base is not None else None
        return from_dict(annotation, value, inner, dotted + ".")  # type: ignore[arg-type]
    if typing.get_origin(annotation) is Literal:
        if value not in args:
            raise UsageError(
                f"{where}: invalid choice {value!r} (choose from {', '.join(map(str, args))})"
            )
        return value
    if typing.get_origin(annotation) is tuple:
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        )
        fixed = args[-1] is not Ellipsis
        if not ok or (len(value) != len(args) if fixed else len(value) < 1):
            raise UsageError(f"{where}: expected a list of integers, got {value!r}")
        return tuple(value)
    if annotation is float and value in ("inf", "-inf", "nan"):
        return float(value)
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, annotation) or (annotation is int and isinstance(value, bool)):
        raise UsageError(f"{where}: expected {_EXPECTED[annotation]}, got {value!r}")
    return value
