"""Checking what a ``config.json`` holds against the types its fields are declared with.

A saved folder's ``config.json`` is data from a file: a value of the wrong JSON type (``"eight"``
for an int, a string for a list) must be refused naming the field and the expected type, not
surface as ``invalid literal for int()`` from deep inside a constructor. The checks are those of
config files (:mod:`tactile_zoo.config_files`, the one type checker and field walker: lossless
coercions only, unknown fields with the did-you-mean of
:func:`~tactile_zoo.validation.unknown_field_error`); here they raise
:class:`~tactile_zoo.hub.CheckpointFormatError` instead (:func:`check_value`,
:func:`check_fields`), and :func:`read_config` reads a ``config.json`` and checks its layout.
Annotations they do not know (``Any``, classes) accept any value: the constructor's own checks
still run.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from .. import config_files
from ..validation import unknown_field_error
from .state_dict import CheckpointFormatError

__all__ = ["check_fields", "check_kwargs", "check_value", "describe", "read_config"]


def describe(value: object) -> str:
    """``str 'eight'``: a value's JSON type and a short repr, for messages."""
    shown = repr(value)
    return f"{type(value).__name__} {shown if len(shown) <= 60 else shown[:57] + '...'}"


def check_value(value: object, hint: Any, where: str) -> None:
    """Refuse ``value`` unless it fits the annotation ``hint``, by the rules config files are
    checked with (:func:`tactile_zoo.config_files.check_value`: lossless coercions only).

    Raises:
        CheckpointFormatError: ``<where>: expected <type>, got <value>``.
    """
    try:
        config_files.check_value(value, hint, where)
    except config_files.ConfigError as err:
        raise CheckpointFormatError(str(err)) from err


def check_fields(cls: type, values: object, where: str) -> None:
    """Refuse a mapping that does not fit dataclass ``cls``: an unknown field, or a value of
    another type than the field's annotation (fields left out are the builder's defaults).
    The walk is :func:`tactile_zoo.config_files.check_fields`'s, the one field checker.

    Raises:
        CheckpointFormatError: naming ``where`` and the field.
    """
    try:
        config_files.check_fields(cls, values, where, require_all=False)
    except config_files.ConfigError as err:
        raise CheckpointFormatError(str(err)) from err


def check_kwargs(
    kwargs: Mapping[str, Any], arguments: Collection[str] | None, config_class: type | None
) -> None:
    """Refuse a ``config.json``'s ``kwargs`` that its builder cannot take: a name not in
    ``arguments`` (``None`` or empty: any name), or a value that does not fit the field of the
    builder's config dataclass ``config_class`` (``None``: unchecked).

    Raises:
        CheckpointFormatError: naming the field.
    """
    unknown = set(kwargs) - set(arguments or kwargs)
    if unknown:
        raise CheckpointFormatError(str(unknown_field_error("kwargs", unknown, arguments or ())))
    if config_class is not None and dataclasses.is_dataclass(config_class):
        fields = {f.name for f in dataclasses.fields(config_class)}
        check_fields(config_class, {k: v for k, v in kwargs.items() if k in fields}, "kwargs")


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
