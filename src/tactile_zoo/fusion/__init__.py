"""Visuo-tactile fusion layers, one module each.

Nothing is imported with the package: the registry imports a fusion's module when the fusion is
first built, and the names below load their module on first access (PEP 562).
"""

from __future__ import annotations

import importlib
from typing import Any

# Public name -> its module.
_LAZY_ATTRS = {
    "CLIPFusion": "clip",
    "CLIPFusionConfig": "clip",
    "ConcatConfig": "concat",
    "ConcatFusion": "concat",
    "ContrastivePretrainer": "clip",
    "FiLMConfig": "film",
    "FiLMFusion": "film",
    "FusionBase": "base",
    "GCAConfig": "gca",
    "GCAFusion": "gca",
    "TokenJoiner": "base",
}
_SUBMODULES = ("base", "clip", "concat", "film", "gca")


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _LAZY_ATTRS:
        return getattr(importlib.import_module(f".{_LAZY_ATTRS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted([*_LAZY_ATTRS, *_SUBMODULES])
