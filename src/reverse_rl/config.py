"""Command-line options generated from a documented, frozen config dataclass, and back.

A config class is the single source of truth of a command: each field's type,
default and the docstring written right under it (as in
:class:`~reverse_rl.agents.ppo.PPOConfig`) become one option with its help
text. Nested config dataclasses become prefixed options (a field
``ppo: PPOConfig`` gives ``--ppo.learning-rate``). Options that are not given
leave no trace in the parsed namespace, so :func:`overrides` returns exactly
what the user typed and :func:`from_dict` lays it over a base (a preset, a
saved run) without resetting anything else::

    add_arguments(parser, TrainConfig)
    args = parser.parse_args(argv)
    config = from_dict(TrainConfig, overrides(args, TrainConfig), base=preset)

Supported field types: ``int``, ``float``, ``str``, ``bool`` (``--flag`` and
``--no-flag``), ``tuple[int, ...]`` (``--hidden 64 64``), ``Literal[...]`` or
a ``choices`` entry in the field's metadata, ``X | None`` (``None`` is only a
default, never typed) and nested config dataclasses; a ``metavar`` entry in the
metadata names the value in the help. :func:`to_dict` and
:func:`from_dict` save and load configs as JSON, tuples included.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import math
import textwrap
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any

from reverse_rl.cli import UsageError

__all__ = [
    "add_arguments",
    "deferred_parser",
    "field_docs",
    "from_dict",
    "option_name",
    "overrides",
    "to_dict",
]

# --------------------------------------------------------------------------------------------
# Reading a config class
# --------------------------------------------------------------------------------------------


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of ``cls`` (inherited fields included), by name.

    Read from the class source with :mod:`ast`: Python keeps no trace of a
    string literal that follows an annotated assignment.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # no source (e.g. built in a REPL): no help text
            continue
        body = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef)).body
        for node, after in zip(body, [*body[1:], None], strict=True):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


@dataclasses.dataclass(frozen=True)
class _Kind:
    """What a field's annotation means for parsing and checking."""

    base: Any
    """``int``, ``float``, ``str``, ``bool``, ``tuple`` or a nested config class."""
    optional: bool = False
    """``None`` is a valid value."""
    choices: tuple[Any, ...] | None = None
    """The allowed values (``Literal`` or ``metadata["choices"]``)."""
    length: int | None = None
    """For tuples: a fixed length, or ``None`` for any length of at least one."""

    @property
    def nested(self) -> bool:
        """The field is itself a config dataclass."""
        return dataclasses.is_dataclass(self.base)


@functools.cache
def _kinds(cls: type) -> dict[str, _Kind]:
    hints = typing.get_type_hints(cls)
    kinds = {}
    for f in dataclasses.fields(cls):
        kinds[f.name] = _kind(hints[f.name], f, cls)
    return kinds


def _kind(annotation: Any, f: dataclasses.Field[Any], cls: type) -> _Kind:
    optional = False
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"{cls.__name__}.{f.name}: unions other than X | None are unsupported")
        optional, annotation = True, rest[0]
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    choices = f.metadata.get("choices")
    if origin is typing.Literal:
        base = type(args[0])
        if any(type(a) is not base for a in args):
            raise TypeError(f"{cls.__name__}.{f.name}: Literal values must share one type")
        return _Kind(base, optional, tuple(args))
    if origin is tuple:
        if not args or any(a not in (int, Ellipsis) for a in args) or args[0] is not int:
            raise TypeError(f"{cls.__name__}.{f.name}: only tuples of int are supported")
        length = None if args[-1] is Ellipsis else len(args)
        return _Kind(tuple, optional, None, length)
    if annotation in (int, float, str, bool) or dataclasses.is_dataclass(annotation):
        return _Kind(annotation, optional, tuple(choices) if choices is not None else None)
    raise TypeError(f"{cls.__name__}.{f.name}: unsupported type {annotation!r}")


def option_name(dotted: str) -> str:
    """The option of a field path: ``ppo.learning_rate`` -> ``--ppo.learning-rate``."""
    return "--" + dotted.replace("_", "-")


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


# --------------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------------


def _parse_int(text: str) -> int:
    """An integer, also written as ``100_000`` or ``1e5`` (the way budgets are written)."""
    try:
        return int(text)
    except ValueError:
        value = float(text)  # ValueError here is argparse's "invalid int value"
        if not value.is_integer():
            raise ValueError(text) from None
        return int(value)


_parse_int.__name__ = "int"  # argparse names the type in its error message

_METAVARS = {int: "N", tuple: "N", float: "X", str: "S"}


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


def _check(kind: _Kind, value: Any, where: str) -> Any:
    """``value`` converted to the field's type, or :class:`UsageError` naming ``where``."""
    if value is None:
        if kind.optional:
            return None
        raise UsageError(f"{where}: a value is required, got null")
    base = kind.base
    ok: bool
    if base is bool:
        ok = isinstance(value, bool)
    elif base is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif base is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif base is str:
        ok = isinstance(value, str)
    elif base is tuple:
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        )
        if ok:
            value = tuple(value)
            ok = len(value) == kind.length if kind.length is not None else len(value) >= 1
    else:
        raise TypeError(f"{where}: nested configs are checked by from_dict")
    if not ok:
        expected = {
            bool: "true or false",
            int: "an integer",
            float: "a number",
            str: "a string",
            tuple: "a list of integers",
        }[base]
        raise UsageError(f"{where}: expected {expected}, got {value!r}")
    if kind.choices is not None and value not in kind.choices:
        raise UsageError(
            f"{where}: invalid choice {value!r} (choose from {', '.join(map(str, kind.choices))})"
        )
    return value


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    prefix: str = "",
    defaults: Any = None,
    description: str | None = None,
) -> None:
    """Add one option per field of ``cls`` (recursively for nested configs) to ``parser``.

    Help texts are the field docstrings with the default shown (taken from
    ``defaults``, an instance, when given). Every option's argparse default
    is suppressed, so only options on the command line reach the namespace;
    see :func:`overrides`. Nested configs get an argument group whose
    ``description`` is their field's docstring.
    """
    docs = field_docs(cls)
    group: Any = parser
    if prefix:
        group = parser.add_argument_group(f"{prefix.rstrip('.')} options", description)
    for f in dataclasses.fields(cls):
        kind = _kinds(cls)[f.name]
        dotted = prefix + f.name
        default = getattr(defaults, f.name) if defaults is not None else _default(f)
        if kind.nested:
            nested_defaults = default if dataclasses.is_dataclass(default) else None
            add_arguments(
                parser, kind.base, dotted + ".", nested_defaults, description=docs.get(f.name)
            )
            continue
        help_text = docs.get(f.name, "")
        if default is not None and default is not dataclasses.MISSING:
            help_text += f" (default: {_show(default)})"
        kwargs: dict[str, Any] = {
            "dest": dotted,
            "default": argparse.SUPPRESS,
            "help": help_text.replace("%", "%%"),
        }
        if kind.base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = _parse_int if kind.base in (int, tuple) else kind.base
            if kind.base is tuple:
                kwargs["nargs"] = kind.length if kind.length is not None else "+"
            if kind.choices is not None:
                kwargs["choices"] = kind.choices  # argparse shows them in place of a metavar
            else:
                kwargs["metavar"] = f.metadata.get("metavar", _METAVARS[kind.base])
        group.add_argument(option_name(dotted), **kwargs)


def overrides(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The options given on the command line, as a nested dict shaped like :func:`to_dict`."""
    given = vars(args)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        kind = _kinds(cls)[f.name]
        dotted = prefix + f.name
        if kind.nested:
            inner = overrides(args, kind.base, dotted + ".")
            if inner:
                out[f.name] = inner
        elif dotted in given:
            value = given[dotted]
            out[f.name] = list(value) if isinstance(value, tuple | list) else value
    return out


def deferred_parser(
    subparsers: Any, name: str, fill: Callable[[argparse.ArgumentParser], None], **kwargs: Any
) -> argparse.ArgumentParser:
    """``subparsers.add_parser(name, **kwargs)`` whose options ``fill(parser)`` adds only
    when this subcommand is parsed (or its help shown).

    For configs that live beside JAX code: ``rrl render`` should not import
    JAX to build the options of ``rrl train``.
    """
    parser = subparsers.add_parser(name, **kwargs)
    parser.__class__ = _deferred_class(type(parser))  # type: ignore[arg-type]  # classes hash
    parser._fill = fill  # type: ignore[attr-defined]
    return parser


@functools.cache
def _deferred_class(base: type) -> type:
    class Deferred(base):  # type: ignore[valid-type, misc]
        """A parser that adds its options on first use."""

        def _ensure_filled(self) -> None:
            fill = self.__dict__.pop("_fill", None)
            if fill is not None:
                fill(self)

        def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
            self._ensure_filled()
            return super().parse_known_args(args, namespace)

        def format_help(self) -> str:
            self._ensure_filled()
            return super().format_help()

        def format_usage(self) -> str:
            self._ensure_filled()
            return super().format_usage()

    Deferred.__name__ = f"Deferred{base.__name__}"
    return Deferred


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------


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
    ``base`` is None); so ``from_dict(cls, overrides(args, cls), base=preset)``
    changes exactly the given options. A wrong key or value raises
    :class:`UsageError` naming the option.
    """
    if not isinstance(data, Mapping):
        raise UsageError(
            f"{option_name(prefix.rstrip('.')) if prefix else 'config'}: "
            f"expected a table of options, got {data!r}"
        )
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UsageError(f"unknown option {option_name(prefix + unknown[0])}")
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        kind = _kinds(cls)[f.name]
        where = option_name(prefix + f.name)
        current = getattr(base, f.name) if base is not None else _default(f)
        if f.name not in data:
            if current is dataclasses.MISSING:
                raise UsageError(f"{where}: a value is required")
            values[f.name] = current
            continue
        value = data[f.name]
        if kind.nested:
            if value is None and kind.optional:
                values[f.name] = None
            else:
                inner_base = current if dataclasses.is_dataclass(current) else None
                values[f.name] = from_dict(kind.base, value, inner_base, prefix + f.name + ".")
            continue
        if kind.base is float and isinstance(value, str) and value in ("inf", "-inf", "nan"):
            value = float(value)
        values[f.name] = _check(kind, value, where)
    return cls(**values)
