"""Tactile encoders; importing this package registers them."""

from . import resnet
from .resnet import ResNetConfig, ResNetEncoder

__all__ = ["ResNetConfig", "ResNetEncoder", "resnet"]
