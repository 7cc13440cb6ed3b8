"""Tactile frames of a set of demonstrations, as pretraining reads them.

:class:`TactileFrames` holds the tactile streams of every sensor of every episode (in memory from
:class:`~tactile_zoo.data.Episode` objects, or lazily from HDF5 episode files) together with
their gripper masks. :meth:`TactileFrames.read` turns sampled ``(episode, frame)`` pairs into a
model-ready batch through a :class:`~tactile_zoo.transforms.TactilePipeline`, pooling the
sensors: each pair contributes one sample per sensor (both DIGITs), with each sensor's own
background (the mean of its first ``num_background_frames`` frames, as at rollout time).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from ..data.episode import Episode
from ..data.hdf5 import GRIPPER_KEY, TACTILE_GROUP, list_episodes, read_episode_info
from ..transforms import TactilePipeline

logger = logging.getLogger(__name__)

EpisodeLike = Episode | str | Path


class TactileFrames:
    """Tactile streams and gripper masks of ``E`` episodes.

    Args:
        episodes: A folder of ``*.hdf5`` episode files, or a sequence of :class:`Episode`
            objects and/or episode file paths.
        sensors: Sensor names to use (default: every tactile stream of each episode).

    Attributes:
        gripper_masks: Per episode, ``(T_i,)`` bool, closed gripper.
        sensors: Per episode, the sensor names read.
        color_order: Channel order of the raw frames (all episodes must agree).
        frame_hw: ``(H, W)`` of the raw tactile frames (all streams must agree).
    """

    def __init__(
        self, episodes: EpisodeLike | Sequence[EpisodeLike], *, sensors: Sequence[str] | None = None
    ) -> None:
        if isinstance(episodes, str | Path) and Path(episodes).is_dir():
            items: list[EpisodeLike] = list(list_episodes(episodes))
            if not items:
                raise FileNotFoundError(f"no *.hdf5 episode files in {episodes}")
        elif isinstance(episodes, Episode | str | Path):
            items = [episodes]
        else:
            items = list(episodes)
        if not items:
            raise ValueError("episodes: expected at least one episode, got none")
        self._streams: list[dict[str, Any]] = []
        self._files: list[h5py.File] = []
        self.gripper_masks: list[np.ndarray] = []
        orders: set[str] = set()
        shapes: set[tuple[int, ...]] = set()
        for item in items:
            if isinstance(item, Episode):
                streams: dict[str, Any] = dict(item.tactile)
                mask = np.asarray(item.gripper_closed, dtype=bool)
                orders.add(item.tactile_color_order)
            elif isinstance(item, str | Path):
                info = read_episode_info(item)
                f = h5py.File(info.path, "r")
                self._files.append(f)
                streams = {n: f[TACTILE_GROUP][n] for n in info.tactile}
                mask = np.asarray(f[GRIPPER_KEY][()], dtype=bool)
                orders.add(info.tactile_color_order)
            else:
                raise TypeError(
                    f"episodes: expected Episode objects or paths, got {type(item).__name__}"
                )
            if sensors is not None:
                missing = [s for s in sensors if s not in streams]
                if missing:
                    raise ValueError(
                        f"episode {len(self._streams)}: no tactile stream(s) {missing}; has {sorted(streams)}"
                    )
                streams = {s: streams[s] for s in sensors}
            if not streams:
                raise ValueError(f"episode {len(self._streams)} has no tactile streams")
            for s in streams.values():
                shapes.add(tuple(s.shape[1:]))
            self._streams.append(streams)
            self.gripper_masks.append(mask)
        if len(orders) != 1:
            raise ValueError(f"episodes disagree on the tactile colour order: {sorted(orders)}")
        if len(shapes) != 1:
            raise ValueError(f"tactile frames must share one shape (H, W, 3), got {sorted(shapes)}")
        self.color_order = orders.pop()
        shape = shapes.pop()
        self.frame_hw = (int(shape[0]), int(shape[1]))
        self.sensors = [list(s) for s in self._streams]
        self._backgrounds: dict[tuple[int, str, int], np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._streams)

    @property
    def num_frames(self) -> int:
        """Total control steps over all episodes."""
        return int(sum(len(m) for m in self.gripper_masks))

    @property
    def sensors_per_sample(self) -> int:
        """Samples each ``(episode, frame)`` pair yields (the sensor count; must be uniform)."""
        counts = {len(s) for s in self.sensors}
        if len(counts) != 1:
            raise ValueError(
                f"episodes have different numbers of tactile sensors: {sorted(counts)}"
            )
        return counts.pop()

    def background(self, episode: int, sensor: str, num_frames: int) -> np.ndarray:
        """``(H, W, 3)`` float32 mean of the first ``num_frames`` frames of one stream (cached)."""
        key = (episode, sensor, num_frames)
        if key not in self._backgrounds:
            stream = self._streams[episode][sensor]
            self._backgrounds[key] = np.asarray(
                stream[: min(num_frames, len(stream))], dtype=np.float32
            ).mean(0)
        return self._backgrounds[key]

    def read(
        self, pairs: np.ndarray | Sequence[tuple[int, int]], pipeline: TactilePipeline
    ) -> torch.Tensor:
        """Preprocess sampled frames of every sensor.

        Args:
            pairs: ``(P, 2)`` ``(episode, frame)`` indices (from a
                :class:`~tactile_zoo.data.GripperGatedSampler`).
            pipeline: The encoder's preprocessing (built for frames in :attr:`color_order`).

        Returns:
            ``(P * S, C, H', W')`` float32; sample ``p * S + s`` is sensor ``s`` at pair ``p``.
        """
        arr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if len(arr) == 0:
            raise ValueError("pairs: expected at least one (episode, frame) pair")
        s_count = self.sensors_per_sample
        out: list[torch.Tensor | None] = [None] * (len(arr) * s_count)
        for episode in np.unique(arr[:, 0]).tolist():
            rows = np.nonzero(arr[:, 0] == episode)[0]
            frames = arr[rows, 1].tolist()
            for s_idx, sensor in enumerate(self.sensors[episode]):
                stream = self._streams[episode][sensor]
                bg = (
                    self.background(episode, sensor, pipeline.num_background_frames)
                    if pipeline.needs_background
                    else None
                )
                x = pipeline.process_at(stream, frames, bg)
                for r, sample in zip(rows.tolist(), x, strict=True):
                    out[r * s_count + s_idx] = sample
        return torch.stack([t for t in out if t is not None])

    def close(self) -> None:
        """Close the HDF5 files opened for lazy reading."""
        for f in self._files:
            f.close()
        self._files.clear()

    def __enter__(self) -> TactileFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["TactileFrames"]
