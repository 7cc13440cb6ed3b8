"""Demonstration data: the in-memory episode, its on-disk format, readers and samplers."""

from .episode import Episode

__all__ = ["Episode"]
