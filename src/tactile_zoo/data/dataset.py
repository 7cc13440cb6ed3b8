"""The one dataset of demonstrations: training windows and frames, each tactile stream model-ready.

:class:`EpisodeDataset` serves, for every step ``t`` of every episode (HDF5 files or in-memory
:class:`~tactile_zoo.data.Episode` objects), the observation at ``t`` and the action chunk
``t .. t + chunk_size - 1`` under LeRobot's key names; ACT training, CLIP pretraining and
tactile-encoder pretraining all read it. Tactile frames go through the encoder's own pipeline
(``tactile_transform``, e.g. ``functools.partial(tactile_zoo.transforms.for_encoder, encoder)``):
the background is the mean of the episode's first ``num_background_frames`` (blank) frames,
estimated once per episode and sensor; encoders that stack frames (Sparsh) get
``[t, max(t - frame_stride, 0)]``. Actions are the recorded targets (``action_mode="absolute"``)
or the chunk relative to the state at ``t`` (``"delta"``, see :mod:`.actions`).

On the robot, the same pipeline object runs live::

    pipeline = dataset.pipeline            # or transforms.for_encoder(encoder, ...)
    stream = pipeline.stream()             # one per sensor, reset at each rollout
    for frame in blank_frames: stream.add_blank(frame)
    obs["observation.tactile.left"] = stream(frame)   # (1, C, H', W')

so training and deployment see identical inputs.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ..constants import (
    ACTION_KEY,
    ACTION_PAD_KEY,
    CAMERA_PREFIX,
    EPISODE_INDEX_KEY,
    FRAME_INDEX_KEY,
    GRIPPER_CLOSED_KEY,
    H5_IMAGES_GROUP,
    H5_TACTILE_GROUP,
    STATE_KEY,
    TACTILE_PREFIX,
)
from ..validation import background_contact_message
from .actions import chunk_moments, delta_entries, to_delta
from .camera import camera_to_tensor
from .episode import Episode
from .episode_reader import (
    FRAME_DTYPE,
    EpisodeInfo,
    episode_read_errors,
    open_episode,
    read_episode_info,
    read_step_arrays,
)
from .hdf5 import list_episodes

logger = logging.getLogger(__name__)

Stats = dict[str, dict[str, torch.Tensor]]


EpisodeSource = str | Path | Episode
#: A tactile pipeline (``tactile_zoo.transforms.TactilePipeline``) or a factory
#: ``colour order -> pipeline`` such as ``partial(for_encoder, encoder)``.
TactileTransform = Any


def _resolve(source: EpisodeSource | Sequence[EpisodeSource]) -> list[Path | Episode]:
    if isinstance(source, str | Path):
        root = Path(source)
        items: list[Path | Episode] = list(list_episodes(root)) if root.is_dir() else [root]
    elif isinstance(source, Episode):
        items = [source]
    else:
        items = [s if isinstance(s, Episode) else Path(s) for s in source]
    if not items:
        raise ValueError(f"no episode files (*.hdf5) in {source}")
    return items


def _memory_info(index: int, ep: Episode) -> EpisodeInfo:
    # Episode checks its frames when built; arrays swapped in afterwards are checked here, so a
    # float frame is never divided by 255 a second time.
    for kind, streams in (("images", ep.images), ("tactile", ep.tactile)):
        for name, frames in streams.items():
            if frames.dtype != FRAME_DTYPE:
                raise TypeError(
                    f"in-memory episode {index}: {kind}[{name!r}] frames must be uint8 "
                    f"(values 0..255), got {frames.dtype}"
                )
    return EpisodeInfo(
        path=Path(f"<in-memory episode {index}>"),
        num_frames=len(ep),
        fps=ep.fps,
        task=ep.task,
        cameras={k: tuple(v.shape[1:]) for k, v in ep.images.items()},
        tactile={k: tuple(v.shape[1:]) for k, v in ep.tactile.items()},
        state_dim=ep.state_dim,
        action_dim=ep.action_dim,
        sensor_serials=dict(ep.sensor_serials),
        tactile_color_order=ep.tactile_color_order,
    )


class EpisodeDataset(Dataset[dict[str, torch.Tensor]]):
    """Windows ``(observation at t, actions t .. t+k-1, action_is_pad)`` over episodes.

    Item ``i`` is step ``t`` of episode ``e`` (episodes in the given order, steps in time order);
    ``dataset[(e, t)]`` addresses it directly, which is what
    :class:`~tactile_zoo.data.GripperGatedSampler` yields. An item holds:

    - ``observation.images.<camera>``: ``(3, H, W)`` float32 RGB in ``[0, 1]``;
    - ``observation.tactile.<sensor>``: ``(C, H', W')`` float32, the encoder's model input
      (only with a ``tactile_transform``);
    - ``observation.state``: ``(state_dim,)`` float32;
    - ``observation.gripper_closed``: ``()`` bool;
    - ``action``: ``(chunk_size, action_dim)`` float32, the targets of steps ``t .. t + k - 1``
      (with ``action_mode="delta"`` the first ``delta_dims`` entries minus ``qpos[t]``); steps
      past the episode end repeat the last action (as LeRobot's clamped indices do) and are
      flagged in
    - ``action_is_pad``: ``(chunk_size,)`` bool;
    - ``episode_index``, ``frame_index``: ``()`` int64.

    Every file's metadata, per-step arrays and stream dtypes are checked when the dataset is
    built (:func:`~tactile_zoo.data.episode_reader.read_episode_info`): a damaged file, or frames that are
    not uint8 (``docs/data.md``, "Frame values"), raise
    :class:`~tactile_zoo.data.episode_reader.EpisodeFileError` naming the file and the dataset before
    any item is served.

    Frames are read lazily: each process opens its own file handles on first use (safe with
    ``DataLoader(num_workers > 0)``), and an item reads only the frames it needs. State, action
    and gripper arrays (a few kB per episode) are loaded up front for :meth:`stats`.

    Args:
        episodes: A folder of ``*.hdf5`` episodes, one file, an :class:`Episode`, or a list of
            files and/or :class:`Episode` objects.
        chunk_size: Actions per window ``k``.
        tactile_transform: The tactile preprocessing: a pipeline built for the episodes' colour
            order, or a factory ``colour order -> pipeline`` (e.g. ``partial(for_encoder,
            encoder, num_background_frames=50)``); ``None`` serves no tactile keys.
        cameras: Cameras to serve (default: all of the first episode's; ``()`` for none).
        tactile_sensors: Tactile sensors to serve (default: all of the first episode's).
        action_mode: ``"absolute"`` (the recorded targets) or ``"delta"`` (the chunk relative to
            the state at ``t`` on the first ``delta_dims`` entries; :mod:`tactile_zoo.data.actions`).
        delta_dims: Leading action entries made relative in ``"delta"`` mode; ``None`` = all but
            the last (the gripper command).
    """

    def __init__(
        self,
        episodes: EpisodeSource | Sequence[EpisodeSource],
        *,
        chunk_size: int = 1,
        tactile_transform: TactileTransform | Callable[..., Any] | None = None,
        cameras: Sequence[str] | None = None,
        tactile_sensors: Sequence[str] | None = None,
        action_mode: str = "absolute",
        delta_dims: int | None = None,
    ) -> None:
        if not isinstance(chunk_size, int) or isinstance(chunk_size, bool) or chunk_size <= 0:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
        self._items = _resolve(episodes)
        self.infos: list[EpisodeInfo] = [
            _memory_info(i, it) if isinstance(it, Episode) else read_episode_info(it)
            for i, it in enumerate(self._items)
        ]
        self.paths = [info.path for info in self.infos]
        self.chunk_size = chunk_size
        first = self.infos[0]
        self.cameras = tuple(cameras) if cameras is not None else tuple(first.cameras)
        if cameras is None and not self.cameras:
            raise ValueError(
                f"{first.path} has no camera streams; pass cameras=() to serve tactile data only"
            )
        self.tactile_sensors: tuple[str, ...] = ()
        self.pipeline: Any = None
        if tactile_transform is not None:
            self.tactile_sensors = (
                tuple(tactile_sensors) if tactile_sensors is not None else tuple(first.tactile)
            )
            if not self.tactile_sensors:
                raise ValueError(f"{first.path} has no tactile streams to transform")
        self._check_consistent()
        if tactile_transform is not None:
            if not (hasattr(tactile_transform, "process_at") or callable(tactile_transform)):
                raise TypeError(
                    "tactile_transform: expected a TactilePipeline or a factory colour order -> "
                    f"pipeline such as partial(for_encoder, encoder), got "
                    f"{type(tactile_transform).__name__}"
                )
            order = first.tactile_color_order
            pipeline: Any = (
                tactile_transform
                if hasattr(tactile_transform, "process_at")
                else tactile_transform(color_order=order)
            )
            if getattr(pipeline, "color_order", order) != order:
                raise ValueError(
                    f"tactile_transform expects {pipeline.color_order} frames but the episodes' "
                    f"tactile frames are {order}; build it with color_order={order!r}"
                )
            self.pipeline = pipeline
        self.num_background_frames = (
            int(self.pipeline.num_background_frames) if self.pipeline is not None else 0
        )
        self.state_dim = first.state_dim
        self.action_dim = first.action_dim
        #: Leading action entries served relative to the state (0 in ``"absolute"`` mode).
        self.delta_dims = delta_entries(action_mode, delta_dims, self.action_dim, self.state_dim)
        self.action_mode = str(action_mode)
        self.fps = first.fps
        self.tasks = [info.task for info in self.infos]
        self._qpos: list[np.ndarray] = []
        self._action: list[np.ndarray] = []
        self._gripper: list[np.ndarray] = []
        for item in self._items:
            if isinstance(item, Episode):
                arrays = (item.qpos, item.action, item.gripper_closed)
            else:
                with open_episode(item) as f:
                    arrays = read_step_arrays(f, item)
            self._qpos.append(np.asarray(arrays[0], dtype=np.float32))
            self._action.append(np.asarray(arrays[1], dtype=np.float32))
            self._gripper.append(np.asarray(arrays[2], dtype=bool))
        self.episode_lengths = np.array([i.num_frames for i in self.infos], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(self.episode_lengths)])
        self._files: dict[int, h5py.File] = {}
        self._pid = os.getpid()
        self._backgrounds: dict[tuple[int, str], torch.Tensor] = {}

    # ------------------------------------------------------------------ metadata

    def _check_consistent(self) -> None:
        first = self.infos[0]
        for info in self.infos:
            missing = [c for c in self.cameras if c not in info.cameras] + [
                s for s in self.tactile_sensors if s not in info.tactile
            ]
            if missing:
                raise ValueError(
                    f"{info.path} lacks streams {missing} (has cameras {list(info.cameras)}, "
                    f"tactile {list(info.tactile)})"
                )
            for kind, names, streams, ref in (
                ("camera", self.cameras, info.cameras, first.cameras),
                ("tactile sensor", self.tactile_sensors, info.tactile, first.tactile),
            ):
                for n in names:
                    if streams[n] != ref.get(n, streams[n]):
                        raise ValueError(
                            f"{info.path}: {kind} {n!r} frames are {streams[n]}, {first.path} has "
                            f"{ref[n]}; a dataset needs one frame size per stream"
                        )
            if (info.state_dim, info.action_dim) != (first.state_dim, first.action_dim):
                raise ValueError(
                    f"{info.path}: state/action dims ({info.state_dim}, {info.action_dim}) differ "
                    f"from {first.path} ({first.state_dim}, {first.action_dim})"
                )
            if self.tactile_sensors and info.tactile_color_order != first.tactile_color_order:
                raise ValueError(
                    f"{info.path}: tactile colour order {info.tactile_color_order} differs from "
                    f"{first.path} ({first.tactile_color_order})"
                )
            if info.fps != first.fps:
                raise ValueError(
                    f"{info.path}: fps {info.fps} differs from {first.path} ({first.fps})"
                )

    @property
    def num_episodes(self) -> int:
        return len(self.infos)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """``(episode_index, frame_index)`` of flat item ``index``."""
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for a dataset of {n} steps")
        index %= n
        ep = int(np.searchsorted(self._starts, index, side="right") - 1)
        return ep, int(index - self._starts[ep])

    def window_indices(self, skip_start_frames: int = 0) -> np.ndarray:
        """Flat indices of the frames at or after ``skip_start_frames`` in each episode.

        Raises:
            ValueError: ``skip_start_frames`` is negative, or leaves no frame of any episode.
        """
        if not isinstance(skip_start_frames, int) or skip_start_frames < 0:
            raise ValueError(f"skip_start_frames must be an int >= 0, got {skip_start_frames!r}")
        kept = [
            np.arange(start + skip_start_frames, start + length, dtype=np.int64)
            for start, length in zip(self._starts[:-1], self.episode_lengths, strict=True)
        ]
        out = np.concatenate(kept) if kept else np.zeros(0, np.int64)
        if out.size == 0:
            raise ValueError(
                f"skip_start_frames={skip_start_frames} leaves no frame: the episodes have "
                f"{self.episode_lengths.tolist()} frames"
            )
        return out

    def gripper_masks(self) -> list[np.ndarray]:
        """Per episode, the ``(T_i,)`` bool gripper-closed flags (for ``GripperGatedSampler``)."""
        return [g.copy() for g in self._gripper]

    def stats(self) -> Stats:
        """Per-dimension mean and (population) std of state and action, as served.

        State: over all steps. Action in ``"absolute"`` mode: over all steps (each recorded
        target once); in ``"delta"`` mode: over every valid (non-padded) entry of every item's
        chunk, since a target's delta depends on the step it is taken from.

        Returns ``{"observation.state": {"mean": (S,), "std": (S,)}, "action": {"mean": (A,),
        "std": (A,)}}`` as float32 tensors, the format ``ACTPolicy.set_normalization`` takes.
        """

        def entry(mean: np.ndarray, var: np.ndarray) -> dict[str, torch.Tensor]:
            std = np.sqrt(np.maximum(var, 0.0))  # a float64 round-off below 0 is a zero spread
            return {
                "mean": torch.from_numpy(mean.astype(np.float32)),
                "std": torch.from_numpy(std.astype(np.float32)),
            }

        qpos = np.concatenate(self._qpos).astype(np.float64)
        out: Stats = {STATE_KEY: entry(qpos.mean(0), qpos.var(0))}
        if self.action_mode == "absolute":
            action = np.concatenate(self._action).astype(np.float64)
            out[ACTION_KEY] = entry(action.mean(0), action.var(0))
            return out
        total, squares, count = np.zeros(self.action_dim), np.zeros(self.action_dim), 0
        for a, q in zip(self._action, self._qpos, strict=True):
            s1, s2, n = chunk_moments(a, q, self.chunk_size, self.delta_dims)
            total, squares, count = total + s1, squares + s2, count + n
        mean = total / count
        out[ACTION_KEY] = entry(mean, squares / count - mean * mean)
        return out

    # ------------------------------------------------------------------ lazy file access

    def _streams(self, ep: int, group: str) -> Any:
        """Episode ``ep``'s camera (``"images"``) or tactile streams, indexable by name."""
        item = self._items[ep]
        if isinstance(item, Episode):
            return item.images if group == "images" else item.tactile
        if self._pid != os.getpid():
            # A forked DataLoader worker must not share the parent's HDF5 handles.
            self._files = {}
            self._pid = os.getpid()
        f = self._files.get(ep)
        if f is None:
            f = self._files[ep] = h5py.File(item, "r")
        return f[H5_IMAGES_GROUP if group == "images" else H5_TACTILE_GROUP]

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_files"] = {}
        return state

    def close(self) -> None:
        """Close the file handles this process opened."""
        if self._pid == os.getpid():
            for f in self._files.values():
                f.close()
        self._files = {}

    def __del__(self) -> None:
        # At interpreter shutdown h5py may already be gone.
        with contextlib.suppress(Exception):
            self.close()

    def background(self, episode_index: int, sensor: str) -> torch.Tensor | None:
        """The ``(H, W, 3)`` float32 background of ``sensor`` in an episode (``None`` if unused).

        The mean of the episode's first ``num_background_frames`` frames, computed once per
        process and cached (``H * W * 12`` bytes per episode and sensor).
        """
        assert self.pipeline is not None
        if not self.pipeline.needs_background:
            return None
        key = (episode_index, sensor)
        bg = self._backgrounds.get(key)
        if bg is None:
            n = min(self.num_background_frames, int(self.episode_lengths[episode_index]))
            where = f"{self.paths[episode_index]} sensor {sensor!r}"
            message = background_contact_message(self._gripper[episode_index], n, where)
            if message is not None:  # once per episode and sensor: the background is cached
                logger.warning(message)
            with episode_read_errors(self.paths[episode_index], f"{H5_TACTILE_GROUP}/{sensor}"):
                frames = self._streams(episode_index, "tactile")[sensor][:n]
            bg = torch.as_tensor(self.pipeline.estimate_background(frames))
            self._backgrounds[key] = bg
        return bg

    # ------------------------------------------------------------------ items

    def __getitem__(self, index: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        if isinstance(index, tuple):
            ep, t = (int(v) for v in index)
            if not 0 <= ep < self.num_episodes or not 0 <= t < self.episode_lengths[ep]:
                raise IndexError(
                    f"(episode, frame) = {index} out of range: {self.num_episodes} episodes, "
                    f"episode lengths {self.episode_lengths.tolist()}"
                )
        else:
            ep, t = self.locate(int(index))
        k, length = self.chunk_size, int(self.episode_lengths[ep])
        stop = min(t + k, length)
        action = np.empty((k, self.action_dim), dtype=np.float32)
        action[: stop - t] = self._action[ep][t:stop]
        action[stop - t :] = self._action[ep][length - 1]
        if self.delta_dims:
            action = to_delta(action, self._qpos[ep][t], self.delta_dims)
        is_pad = np.zeros(k, dtype=bool)
        is_pad[stop - t :] = True
        item: dict[str, torch.Tensor] = {}
        # A corrupt chunk met mid-training names the file and the stream.
        with episode_read_errors(self.paths[ep], f"frame {t} of {H5_IMAGES_GROUP}"):
            for cam in self.cameras:
                key = CAMERA_PREFIX + cam
                item[key] = camera_to_tensor(self._streams(ep, "images")[cam][t], key)
        if self.pipeline is not None:
            with torch.no_grad(), episode_read_errors(self.paths[ep], H5_TACTILE_GROUP):
                streams = self._streams(ep, "tactile")
                for s in self.tactile_sensors:
                    x = self.pipeline.process_at(streams[s], [t], background=self.background(ep, s))
                    item[TACTILE_PREFIX + s] = x[0]
        item[STATE_KEY] = torch.from_numpy(self._qpos[ep][t].copy())
        item[GRIPPER_CLOSED_KEY] = torch.tensor(bool(self._gripper[ep][t]))
        item[ACTION_KEY] = torch.from_numpy(action)
        item[ACTION_PAD_KEY] = torch.from_numpy(is_pad)
        item[EPISODE_INDEX_KEY] = torch.tensor(ep, dtype=torch.int64)
        item[FRAME_INDEX_KEY] = torch.tensor(t, dtype=torch.int64)
        return item
