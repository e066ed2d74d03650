"""The typed configs as the command line and as TOML files: one source for every setting and its default.

Each stage's settings are a frozen dataclass whose fields carry a docstring (the string right after the
field). This module turns such a dataclass into ``argparse`` flags (``--field-name``; a nested config's
fields as ``--section.field-name``; the field's docstring and default as the help), reads a TOML file of
the same shape, resolves defaults < TOML file < flags into an instance, and writes an instance back as
TOML (``--print-config``; every run writes it beside its outputs).

A generator of our own rather than ``tyro``: errors stay one line like every other input error, the
flags are the TOML keys, and the core install needs nothing more. TOML has no null: a field whose value
is None is left out of the written file, and only fields whose default is None may be None.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import sys
import textwrap
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from satsfm.errors import SatsfmError
from satsfm.io.jsonfile import read_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[import-not-found]

SEP = "."


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's docstring (the string literal right after it in the class body), by field name."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):  # fmt: skip
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _optional(tp: Any) -> Any:
    """``X`` of ``X | None``, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` (from TOML or a flag) as a field of type ``tp``; a one-line error when it is not one."""
    inner = _optional(tp)
    if inner is not None:
        return None if value is None else _coerce(value, inner, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise SatsfmError(f"{where}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise SatsfmError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise SatsfmError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise SatsfmError(f"{where}: expected a string, got {value!r}")
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise SatsfmError(f"{where}: expected a list, got {value!r}")
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            raise SatsfmError(f"{where}: expected {len(items)} values, got {len(value)}")
        return tuple(_coerce(v, t, where) for v, t in zip(value, items, strict=True))
    raise SatsfmError(f"{where}: settings of type {tp} are not supported")


def from_mapping(cls: type, data: Mapping[str, Any], where: str, base: Any = None) -> Any:
    """An instance of config ``cls``: ``base`` (default: the defaults) with ``data``'s keys (nested
    mappings for nested configs) replacing its values; a one-line error for an unknown key or a bad value."""
    base = cls() if base is None else base
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise SatsfmError(f"{where or 'config'}: unknown setting {unknown[0]!r} (known: {', '.join(sorted(names))})")
    changes = {}
    for name, value in data.items():
        tp, key = hints[name], f"{where}{SEP}{name}" if where else name
        if _is_config(tp):
            if not isinstance(value, Mapping):
                raise SatsfmError(f"{key}: expected a table of settings, got {value!r}")
            changes[name] = from_mapping(tp, value, key, getattr(base, name))
        else:
            changes[name] = _coerce(value, tp, key)
    return dataclasses.replace(base, **changes)


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a mapping; one-line errors for a missing or malformed file."""
    text = read_text(path, "config file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SatsfmError(f"malformed TOML in {path}: {exc}") from None


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def to_toml(conf: Any, table: str = "") -> str:
    """A config as TOML: its own fields, then a table per nested config (None values left out)."""
    lines, tables = [], []
    for f in dataclasses.fields(conf):
        value = getattr(conf, f.name)
        if dataclasses.is_dataclass(value):
            tables.append(to_toml(value, f"{table}{SEP}{f.name}" if table else f.name))
        elif value is not None:
            lines.append(f"{f.name} = {_toml_value(value)}")
    head = [f"[{table}]"] if table and lines else []
    return "\n\n".join(part for part in ["\n".join(head + lines), *tables] if part) + ("\n" if not table else "")


def _flag(path: str) -> str:
    return "--" + path.replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "",
                  aliases: Mapping[str, tuple[str, ...]] | None = None, defaults: Any = None) -> None:  # fmt: skip
    """A flag per field of config ``cls`` (recursively), with ``aliases`` (field path -> extra flags);
    each flag's value lands in the namespace under its field path, only when given. ``defaults``: the
    instance whose values the help shows (``cls()``; a nested config's, as its parent sets it)."""
    group = parser.add_argument_group(prefix.rstrip(SEP) or None, (cls.__doc__ or "").split("\n")[0] or None)
    docs, hints = field_docs(cls), _hints(cls)
    defaults = cls() if defaults is None else defaults
    for f in dataclasses.fields(cls):
        path, tp = prefix + f.name, hints[f.name]
        if _is_config(tp):
            add_arguments(parser, tp, path + SEP, aliases, getattr(defaults, f.name))
            continue
        default = getattr(defaults, f.name)
        shown = "none" if default is None else " ".join(map(str, default)) if isinstance(default, tuple) else default
        help_text = f"{docs.get(f.name, '')} (default: {shown})".strip().replace("%", "%%")
        flags = [_flag(path), *(aliases or {}).get(path, ())]
        kind = _optional(tp) or tp
        common: dict[str, Any] = {"dest": path, "default": argparse.SUPPRESS, "help": help_text}
        if kind is bool:
            group.add_argument(*flags, action=argparse.BooleanOptionalAction, **common)
        elif typing.get_origin(kind) is tuple:
            item = typing.get_args(kind)[0]
            group.add_argument(*flags, nargs="+", type=item, metavar=item.__name__.upper(), **common)
        else:
            group.add_argument(*flags, type=kind, metavar=kind.__name__.upper(), **common)


def given_settings(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The flags given for config ``cls`` (``add_arguments``) as a nested mapping like a TOML file's."""
    out: dict[str, Any] = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        path = prefix + f.name
        if _is_config(hints[f.name]):
            nested = given_settings(args, hints[f.name], path + SEP)
            if nested:
                out[f.name] = nested
        elif hasattr(args, path):
            value = getattr(args, path)
            out[f.name] = list(value) if isinstance(value, list) else value
    return out


def resolve(cls: type, args: argparse.Namespace, config_path: str | Path | None = None, base: Any = None) -> Any:
    """Config ``cls`` from its defaults (or ``base``), then a TOML file, then the flags given (each
    overriding the last)."""
    conf = cls() if base is None else base
    if config_path is not None:
        conf = from_mapping(cls, read_toml(config_path), "", conf)
    return from_mapping(cls, given_settings(args, cls), "", conf)
