"""Reading a saved folder's ``config.json`` and checking it: its layout, the component it
names and the types of its fields.

A saved folder's ``config.json`` is data from a file: a value of the wrong JSON type (``"eight"``
for an int, a string for a list) must be refused naming the field and the expected type, not
surface as ``invalid literal for int()`` from deep inside a constructor. The checks are those of
config files (:mod:`tactile_zoo.config_files`, the one type checker and field walker: lossless
coercions only, unknown fields with the did-you-mean of
:func:`~tactile_zoo.validation.unknown_field_error`); here they raise
:class:`~tactile_zoo.hub.CheckpointFormatError` instead (:func:`check_value`,
:func:`check_fields`). :func:`read_config` reads a ``config.json`` and checks its layout,
:func:`saved_config` finds a saved folder's, and :func:`saved_component_config` is what a
builder loading a folder as one component reads: the folder's identity (else
:class:`CheckpointConfigError`) and its arguments checked in one call. Annotations they do not
know (``Any``, classes) accept any value: the constructor's own checks still run.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from .. import config_files
from ..constants import CONFIG_NAME, WEIGHTS_NAME
from ..validation import unknown_field_error
from .state_dict import CheckpointFormatError

__all__ = [
    "CheckpointConfigError",
    "check_fields",
    "check_kwargs",
    "check_saved_identity",
    "check_value",
    "describe",
    "read_config",
    "saved_component_config",
    "saved_config",
]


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


class CheckpointConfigError(ValueError):
    """A saved folder's ``config.json`` describes another component (``clip_t`` loaded as
    ``clip_r``), or another configuration of it, than the module its weights are loaded into."""


def saved_config(path: str | Path) -> dict[str, Any] | None:
    """The ``config.json`` of a folder written by ``save_pretrained`` (or of the
    ``model.safetensors`` file in one), or ``None`` for anything else (upstream checkpoints).

    Raises:
        CheckpointFormatError: a folder holds both files but its ``config.json`` is not ours.
    """
    path = Path(path)
    if path.is_dir():
        if (path / CONFIG_NAME).is_file() and (path / WEIGHTS_NAME).is_file():
            return read_config(path / CONFIG_NAME)
        return None
    if path.name != WEIGHTS_NAME or not (path.parent / CONFIG_NAME).is_file():
        return None
    # A hub snapshot of upstream weights may hold the upstream library's own config.json.
    try:
        return read_config(path.parent / CONFIG_NAME)
    except (CheckpointFormatError, UnicodeDecodeError):
        return None


def check_saved_identity(saved: Mapping[str, Any], kind: str, name: str, source: str) -> None:
    """Refuse loading the folder ``source`` (its config ``saved``) as ``kind`` ``name``.

    Raises:
        CheckpointConfigError: the folder holds another kind or name of component.
    """
    if (saved["kind"], saved["name"]) == (kind, name):
        return
    how = (
        f"create_{saved['kind']}({saved['name']!r}, checkpoint=...)"
        if saved["kind"] in ("encoder", "fusion")
        else "tactile_zoo.from_pretrained"
    )
    raise CheckpointConfigError(
        f"{source} holds the {saved['kind']} {saved['name']!r}, not the {kind} {name!r}: its "
        f"weights were trained as {saved['name']!r}; load the folder with {how}"
    )


def saved_component_config(
    path: str | Path,
    kind: str,
    name: str,
    *,
    arguments: Collection[str] | None = None,
    config_class: type | None = None,
) -> dict[str, Any] | None:
    """:func:`saved_config` of ``path``, which is to be loaded as ``kind`` ``name`` by a
    builder taking ``arguments`` into ``config_class`` (:func:`.config_check.check_kwargs`):
    ``None`` for anything but a saved folder (upstream checkpoints).

    Raises:
        CheckpointConfigError: the folder holds another kind or name of component.
        CheckpointFormatError: as :func:`saved_config`; or a saved argument the builder does
            not take, or of the wrong type (naming the folder and the field).
    """
    saved = saved_config(path)
    if saved is not None:
        check_saved_identity(saved, kind, name, str(path))
        try:
            check_kwargs(saved["kwargs"], arguments, config_class)
        except CheckpointFormatError as err:
            raise CheckpointFormatError(f"{path}: {err}") from err
    return saved
