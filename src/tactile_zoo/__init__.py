"""tactile_zoo: tactile encoders, visuo-tactile fusion and ACT for touch-aware manipulation.

Typical use::

    import tactile_zoo as tz
    obs_encoder = tz.build("resnet18", fusion="concat")
    tz.list_encoders("sp*")
"""

from __future__ import annotations

import logging

# pretrain is a callable package: tactile_zoo.pretrain(encoder_name, dataset, out_dir, ...).
from . import act, encoders, fusion, pretrain  # noqa: F401  (registers the components, act_policy factory)
from .hub import CheckpointFormatError, CheckpointMismatchError, WeightSource, from_pretrained
from .observation import ObservationEncoder, build
from .protocols import Fusion, InputSpec, TactileEncoder, check_encoder, check_fusion
from .registry import (
    create_encoder,
    create_fusion,
    list_encoders,
    list_fusions,
    register_encoder,
    register_fusion,
)

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = [
    "CheckpointFormatError",
    "CheckpointMismatchError",
    "Fusion",
    "InputSpec",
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
    "pretrain",
    "register_encoder",
    "register_fusion",
]
