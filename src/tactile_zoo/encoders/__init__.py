"""Tactile encoders; importing this package registers them."""

from . import resnet, sarl, sparsh, t3, unit
from .resnet import ResNetConfig, ResNetEncoder
from .sarl import SARLEncoder
from .sparsh import SparshConfig, SparshEncoder
from .t3 import T3Config, T3Encoder
from .unit import UniTConfig, UniTEncoder

__all__ = [
    "ResNetConfig",
    "ResNetEncoder",
    "SARLEncoder",
    "SparshConfig",
    "SparshEncoder",
    "T3Config",
    "T3Encoder",
    "UniTConfig",
    "UniTEncoder",
    "resnet",
    "sarl",
    "sparsh",
    "t3",
    "unit",
]
