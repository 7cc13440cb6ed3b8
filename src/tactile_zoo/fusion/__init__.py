"""Visuo-tactile fusion layers; importing this package registers them."""

from . import clip, concat, film, gca
from .base import FusionBase, TokenJoiner
from .clip import CLIPFusion, CLIPFusionConfig, ContrastivePretrainer
from .concat import ConcatConfig, ConcatFusion
from .film import FiLMConfig, FiLMFusion
from .gca import GCAConfig, GCAFusion

__all__ = [
    "CLIPFusion",
    "CLIPFusionConfig",
    "ConcatConfig",
    "ConcatFusion",
    "ContrastivePretrainer",
    "FiLMConfig",
    "FiLMFusion",
    "FusionBase",
    "GCAConfig",
    "GCAFusion",
    "TokenJoiner",
    "clip",
    "concat",
    "film",
    "gca",
]
