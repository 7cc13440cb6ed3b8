"""Visuo-tactile fusion layers; importing this package registers them."""

from . import concat
from .base import FusionBase, TokenJoiner
from .concat import ConcatConfig, ConcatFusion

__all__ = ["ConcatConfig", "ConcatFusion", "FusionBase", "TokenJoiner", "concat"]
