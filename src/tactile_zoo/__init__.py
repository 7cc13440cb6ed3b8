"""tactile_zoo: tactile encoders, visuo-tactile fusion and ACT for touch-aware manipulation.

Typical use::

    import tactile_zoo as tz
    obs_encoder = tz.build("resnet18", fusion="concat")
    tz.list_encoders("sp*")

Importing the package loads only its core (registry, hub, protocols: torch and safetensors).
Everything else (``tz.build``, ``tz.ObservationEncoder``, and subpackages such as ``tz.act`` or
``tz.data``) is imported on first access, and an encoder's module (timm, ...) only when the
encoder is built.
"""

from __future__ import annotations

import importlib
import logging
from typing import TYPE_CHECKING, Any

from .hub import CheckpointFormatError, CheckpointMismatchError, WeightSource
from .protocols import Fusion, InputSpec, TactileEncoder, check_encoder, check_fusion
from .registry import (
    create_encoder,
    create_fusion,
    from_pretrained,
    list_encoders,
    list_fusions,
    register_encoder,
    register_fusion,
)

if TYPE_CHECKING:
    from .observation import ObservationEncoder, build
    from .observation_config import ObservationConfig

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

# Public names defined outside the core, by the module that defines them.
_LAZY_ATTRS = {
    "ObservationConfig": "observation_config",
    "ObservationEncoder": "observation",
    "build": "observation",
}


def __getattr__(name: str) -> Any:
    """PEP 562: the names of ``_LAZY_ATTRS`` and the subpackages, imported on first access."""
    if name in _LAZY_ATTRS:
        return getattr(importlib.import_module(f".{_LAZY_ATTRS[name]}", __name__), name)
    if not name.startswith("_"):
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":  # the submodule exists, one of its imports not
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY_ATTRS})


__all__ = [
    "CheckpointFormatError",
    "CheckpointMismatchError",
    "Fusion",
    "InputSpec",
    "ObservationConfig",
    "ObservationEncoder",
    "TactileEncoder",
    "WeightSource",
    "__version__",
    "build",
    "check_encoder",
    "check_fusion",
    "create_encoder",
    "create_fusion",
    "from_pretrained",
    "list_encoders",
    "list_fusions",
    "register_encoder",
    "register_fusion",
]
