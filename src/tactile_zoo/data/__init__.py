"""Demonstration data: the in-memory episode, its on-disk format, readers and samplers."""

from .dataset import EpisodeDataset
from .episode import Episode
from .episode_reader import EpisodeInfo, read_episode, read_episode_info
from .hdf5 import (
    EpisodeWriter,
    compress_episode,
    episode_path,
    list_episodes,
    write_episode,
)
from .samplers import GripperGatedSampler
from .synthetic import SyntheticScene, make_synthetic_episodes, synthetic_episode

__all__ = [
    "Episode",
    "EpisodeDataset",
    "EpisodeInfo",
    "EpisodeWriter",
    "GripperGatedSampler",
    "SyntheticScene",
    "compress_episode",
    "episode_path",
    "list_episodes",
    "make_synthetic_episodes",
    "read_episode",
    "read_episode_info",
    "synthetic_episode",
    "write_episode",
]
