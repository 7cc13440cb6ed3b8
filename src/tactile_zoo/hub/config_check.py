"""Checking what a ``config.json`` holds against the types its fields are declared with.

A saved folder's ``config.json`` is data from a file: a value of the wrong JSON type (``"eight"``
for an int, a string for a list) must be refused naming the field and the expected type, not
surface as ``invalid literal for int()`` from deep inside a constructor. :func:`check_value`
checks one JSON value against a type annotation (``int``, ``float``, ``bool``, ``str``, ``None``,
``Literal``, unions, tuples, lists, mappings, nested dataclasses); :func:`check_fields` checks
a mapping against a dataclass, unknown fields included (with the did-you-mean of
:func:`~tactile_zoo.validation.unknown_field_error`); :func:`read_config` reads a
``config.json`` and checks its layout. Annotations it does not know (``Any``,
classes) accept any value: the constructor's own checks still run.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..validation import unknown_field_error
from .state_dict import CheckpointFormatError

__all__ = ["check_fields", "check_value", "describe", "read_config"]


def describe(value: object) -> str:
    """``str 'eight'``: a value's JSON type and a short repr, for messages."""
    shown = repr(value)
    return f"{type(value).__name__} {shown if len(shown) <= 60 else shown[:57] + '...'}"


def _name(hint: Any) -> str:
    if hint is type(None):
        return "null"
    if isinstance(hint, type):
        return hint.__name__
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " | ".join(_name(a) for a in typing.get_args(hint))
    return str(hint).replace("typing.", "")


def _matches(value: object, hint: Any, where: str) -> bool:
    """Whether ``value`` fits ``hint``; nested problems raise with their own field name."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any or isinstance(hint, typing.TypeVar):
        return True
    if hint is None or hint is type(None):
        return value is None
    if origin is typing.Union or origin is types.UnionType:
        arms = [a for a in args if a is not type(None)]
        if value is None:
            return len(arms) < len(args)
        if len(arms) == 1:  # Optional[X]: X's own message names the nested field
            return _matches(value, arms[0], where)
        return any(_fits(value, a) for a in arms)
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in args)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (tuple, list, Sequence) or hint in (tuple, list):
        if not isinstance(value, list | tuple):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                return False
            for i, (v, a) in enumerate(zip(value, args, strict=True)):
                check_value(v, a, f"{where}[{i}]")
            return True
        item = args[0] if args else Any
        for i, v in enumerate(value):
            check_value(v, item, f"{where}[{i}]")
        return True
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            return False
        item = args[1] if len(args) == 2 else Any
        for k, v in value.items():
            check_value(v, item, f"{where}.{k}")
        return True
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            return False
        check_fields(hint, value, where)
        return True
    return True  # a class or construct this checker does not know: the constructor decides


def _fits(value: object, hint: Any) -> bool:
    try:
        return _matches(value, hint, "")
    except CheckpointFormatError:
        return False


def check_value(value: object, hint: Any, where: str) -> None:
    """Refuse ``value`` unless it fits the annotation ``hint``.

    Raises:
        CheckpointFormatError: ``<where>: expected <type>, got <type> <value>``.
    """
    if not _matches(value, hint, where):
        raise CheckpointFormatError(f"{where}: expected {_name(hint)}, got {describe(value)}")


def check_fields(cls: type, values: object, where: str) -> None:
    """Refuse a mapping that does not fit dataclass ``cls``: an unknown field, or a value of
    another type than the field's annotation.

    Raises:
        CheckpointFormatError: naming ``where`` and the field.
    """
    if not isinstance(values, Mapping):
        raise CheckpointFormatError(
            f"{where}: expected a mapping of {cls.__name__} fields, got {describe(values)}"
        )
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(fields)
    if unknown:
        raise CheckpointFormatError(str(unknown_field_error(where, unknown, fields)))
    try:
        hints = typing.get_type_hints(cls)
    except (NameError, TypeError):  # an annotation that cannot be resolved at runtime
        return
    for key, value in values.items():
        check_value(value, hints.get(key, Any), f"{where}.{key}")


#: The fields of a tactile_zoo ``config.json`` and their JSON types.
_CONFIG_FIELDS: dict[str, tuple[type, ...]] = {
    "kind": (str,),
    "name": (str,),
    "kwargs": (dict,),
    "format_version": (int,),
}


def read_config(config_path: str | Path) -> dict[str, Any]:
    """Read a tactile_zoo ``config.json`` and check its layout (not whether its kind exists).

    Raises:
        CheckpointFormatError: not UTF-8 JSON, not an object, a missing or unknown field, or a
            field of the wrong type (each naming the file and the field).
    """
    config_path = Path(config_path)
    try:
        cfg = json.loads(config_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointFormatError(f"{config_path} is not valid JSON: {err}") from err
    if not isinstance(cfg, dict):
        raise CheckpointFormatError(
            f"{config_path} is not a tactile_zoo config: expected a JSON object with kind, name "
            f"and kwargs, got {describe(cfg)}"
        )
    missing = [k for k in ("kind", "name", "kwargs") if k not in cfg]
    if missing:
        raise CheckpointFormatError(
            f"{config_path} is not a tactile_zoo config: expected keys kind, name and kwargs "
            f"(a mapping), missing {missing}"
        )
    unknown = set(cfg) - set(_CONFIG_FIELDS)
    if unknown:
        raise CheckpointFormatError(
            f"{config_path}: {unknown_field_error('config.json', unknown, _CONFIG_FIELDS)}"
        )
    for key, types_ in _CONFIG_FIELDS.items():
        if key in cfg and (not isinstance(cfg[key], types_) or isinstance(cfg[key], bool)):
            expected = {str: "a string", dict: "a mapping", int: "an int"}[types_[0]]
            raise CheckpointFormatError(
                f"{config_path}: field {key!r}: expected {expected}, got {describe(cfg[key])}"
            )
    return cfg
