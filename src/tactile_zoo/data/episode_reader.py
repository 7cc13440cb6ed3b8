"""Reading episode files (layout in :mod:`tactile_zoo.data.hdf5`): metadata with checks, whole
episodes, and :class:`EpisodeFileError`, which names the file and the dataset inside it.

A truncated file (an interrupted copy or recording), a corrupt chunk or a file in another
layout fails when its metadata is read, i.e. when a dataset is built on it, with one error that
says which file and which stream, instead of h5py's ``OSError`` from deep inside a training
step. ``tactile-zoo check-data DIR`` (:mod:`tactile_zoo.data.check`) also decodes every frame.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..constants import (
    EPISODE_FORMAT_VERSION,
    H5_ACTION_KEY,
    H5_GRIPPER_KEY,
    H5_IMAGES_GROUP,
    H5_QPOS_KEY,
    H5_TACTILE_GROUP,
    PARTIAL_SUFFIX,
)
from ..protocols import ColorOrder
from .episode import Episode

#: Root attribute of a recording kept after an interruption (``EpisodeWriter.keep_partial``).
INTERRUPTED_ATTR = "interrupted"
#: Root attribute saying what interrupted it.
INTERRUPTED_BY_ATTR = "interrupted_by"


@dataclass(frozen=True)
class EpisodeInfo:
    """What an episode file holds, read from its metadata without touching the frames.

    Attributes:
        path: The file.
        num_frames: ``T``.
        fps: Control rate in Hz.
        task: Task name.
        cameras: Camera name -> frame shape ``(H, W, 3)``, in stream order.
        tactile: Tactile sensor name -> frame shape ``(H, W, 3)``, in stream order.
        state_dim: Width of ``/observations/qpos``.
        action_dim: Width of ``/action``.
        sensor_serials: Sensor name -> serial.
        tactile_color_order: Channel order of the tactile frames.
        format_version: The file's format version.
    """

    path: Path
    num_frames: int
    fps: float
    task: str
    cameras: dict[str, tuple[int, int, int]]
    tactile: dict[str, tuple[int, int, int]]
    state_dim: int
    action_dim: int
    sensor_serials: dict[str, str] = field(default_factory=dict)
    tactile_color_order: ColorOrder = "BGR"
    format_version: int = EPISODE_FORMAT_VERSION


class EpisodeFileError(ValueError):
    """An episode file that cannot be read or is not a valid episode.

    The message starts with the file and, where one is to blame, the dataset inside it
    (``episode_000003.hdf5 [/observations/tactile/left]: ...``).

    Attributes:
        path: The file.
        dataset: The HDF5 dataset path inside it, or ``None`` when the file as a whole is bad.
        reason: What is wrong, without the location.
    """

    def __init__(self, path: str | Path, reason: str, dataset: str | None = None) -> None:
        self.path = Path(path)
        self.dataset = dataset
        self.reason = reason
        where = f"{self.path} [/{dataset}]" if dataset else str(self.path)
        super().__init__(f"{where}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:  # DataLoader workers pickle their exceptions
        return (type(self), (self.path, self.reason, self.dataset))


def stream_keys(info: EpisodeInfo) -> list[str]:
    """The HDF5 paths of an episode's frame streams: its cameras, then its tactile sensors."""
    return [f"{H5_IMAGES_GROUP}/{n}" for n in info.cameras] + [
        f"{H5_TACTILE_GROUP}/{n}" for n in info.tactile
    ]


@contextlib.contextmanager
def episode_read_errors(path: str | Path, dataset: str | None = None) -> Iterator[None]:
    """Turn h5py's ``OSError`` inside the block into an :class:`EpisodeFileError` naming the
    file and ``dataset``: a truncated file or a corrupt chunk, met while reading."""
    try:
        yield
    except OSError as err:
        raise EpisodeFileError(
            path, f"cannot be read ({err}); the file is truncated or corrupt", dataset
        ) from err


@contextlib.contextmanager
def open_episode(path: str | Path) -> Iterator[h5py.File]:
    """Open an episode file for reading.

    Raises:
        FileNotFoundError: no such file.
        EpisodeFileError: it is not a readable HDF5 file (truncated by an interrupted copy or
            recording, or another format).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise EpisodeFileError(
            path,
            f"is not a readable HDF5 file ({err}); it is truncated (an interrupted copy or "
            "recording?) or corrupt: copy it again or remove it",
        ) from err
    with f:
        yield f


def _require(f: h5py.File, key: str, path: Path) -> Any:
    if key not in f:
        raise EpisodeFileError(
            path,
            f"not a tactile_zoo episode: missing {key!r} (expected /{H5_IMAGES_GROUP}, "
            f"/{H5_TACTILE_GROUP}, /{H5_QPOS_KEY}, /{H5_GRIPPER_KEY}, /{H5_ACTION_KEY})",
            key,
        )
    return f[key]


def _ordered(group: h5py.Group, attr: str | None, path: Path) -> list[str]:
    # The JSON list in the root attributes fixes the stream order; group iteration is only a
    # fallback for files written by other tools.
    names = list(group)
    if attr is None:
        return names
    try:
        listed = json.loads(attr)
    except (json.JSONDecodeError, TypeError) as err:
        raise EpisodeFileError(path, f"the stream-order attribute is not JSON: {err}") from err
    order = [n for n in listed if n in group]
    return order + [n for n in names if n not in order]


def _check_shape(ds: Any, key: str, path: Path, ndim: int, t: int | None, what: str) -> None:
    shape = tuple(ds.shape)
    if len(shape) != ndim or (ndim == 4 and shape[-1] != 3):
        raise EpisodeFileError(path, f"expected {what}, got shape {shape}", key)
    if t is not None and shape[0] != t:
        raise EpisodeFileError(
            path, f"has {shape[0]} entries but /{H5_QPOS_KEY} has {t} (a truncated stream?)", key
        )


def _info(f: h5py.File, path: Path) -> EpisodeInfo:
    if bool(f.attrs.get(INTERRUPTED_ATTR, False)) or path.name.endswith(PARTIAL_SUFFIX):
        reason = f.attrs.get(INTERRUPTED_BY_ATTR, "the recording did not finish")
        raise EpisodeFileError(
            path,
            f"an interrupted recording ({reason}), not a complete episode; it was kept for "
            "inspection only",
        )
    version = int(f.attrs.get("format_version", 0))
    if not 1 <= version <= EPISODE_FORMAT_VERSION:
        raise EpisodeFileError(
            path,
            f"unsupported episode format_version {version} (this tactile_zoo reads "
            f"1..{EPISODE_FORMAT_VERSION}); upgrade tactile_zoo to read newer files",
        )
    images = _require(f, H5_IMAGES_GROUP, path)
    tactile = _require(f, H5_TACTILE_GROUP, path)
    if "fps" not in f.attrs:
        raise EpisodeFileError(path, "the root attribute 'fps' (control rate in Hz) is missing")
    qpos = _require(f, H5_QPOS_KEY, path)
    _check_shape(qpos, H5_QPOS_KEY, path, 2, None, "(T, state_dim) state")
    t = int(qpos.shape[0])
    _check_shape(_require(f, H5_ACTION_KEY, path), H5_ACTION_KEY, path, 2, t, "(T, action_dim)")
    _check_shape(_require(f, H5_GRIPPER_KEY, path), H5_GRIPPER_KEY, path, 1, t, "(T,) flags")
    cameras = {
        n: tuple(images[n].shape[1:]) for n in _ordered(images, f.attrs.get("cameras"), path)
    }
    sensors = {
        n: tuple(tactile[n].shape[1:])
        for n in _ordered(tactile, f.attrs.get("tactile_sensors"), path)
    }
    for group_key, group, streams in (
        (H5_IMAGES_GROUP, images, cameras),
        (H5_TACTILE_GROUP, tactile, sensors),
    ):
        for name in streams:
            key = f"{group_key}/{name}"
            _check_shape(group[name], key, path, 4, t, "(T, H, W, 3) frames")
    # The per-step vectors are small: reading them here makes a corrupt chunk fail when a
    # dataset is built, not in the middle of training.
    for key in (H5_QPOS_KEY, H5_ACTION_KEY, H5_GRIPPER_KEY):
        with episode_read_errors(path, key):
            f[key][()]
    try:
        serials = json.loads(f.attrs.get("sensor_serials", "{}"))
    except (json.JSONDecodeError, TypeError) as err:
        raise EpisodeFileError(path, f"the attribute 'sensor_serials' is not JSON: {err}") from err
    return EpisodeInfo(
        path=path,
        num_frames=t,
        fps=float(f.attrs["fps"]),
        task=str(f.attrs.get("task", "")),
        cameras=cameras,
        tactile=sensors,
        state_dim=int(qpos.shape[1]),
        action_dim=int(f[H5_ACTION_KEY].shape[1]),
        sensor_serials=serials,
        tactile_color_order=str(f.attrs.get("tactile_color_order", "BGR")),  # type: ignore[arg-type]
        format_version=version,
    )


def read_episode_info(path: str | Path) -> EpisodeInfo:
    """Read the metadata of an episode file (shapes, names, attributes), not its frames.

    Every stream's length is checked against ``/observations/qpos``, the required datasets
    must exist with the documented ranks, and the small per-step arrays must be readable.

    Raises:
        FileNotFoundError: no such file.
        EpisodeFileError: truncated, corrupt or not an episode (naming the dataset at fault).
    """
    path = Path(path)
    with open_episode(path) as f, episode_read_errors(path):
        return _info(f, path)


def read_episode(path: str | Path) -> Episode:
    """Read a whole episode file into memory (use :class:`EpisodeDataset` for lazy access).

    Raises:
        FileNotFoundError: no such file.
        EpisodeFileError: as :func:`read_episode_info`, or a frame chunk cannot be decoded.
    """
    path = Path(path)
    with open_episode(path) as f:
        with episode_read_errors(path):
            info = _info(f, path)

        def read(key: str) -> np.ndarray:
            with episode_read_errors(path, key):
                return f[key][()]

        return Episode(
            images={n: read(f"{H5_IMAGES_GROUP}/{n}") for n in info.cameras},
            tactile={n: read(f"{H5_TACTILE_GROUP}/{n}") for n in info.tactile},
            qpos=read(H5_QPOS_KEY).astype(np.float32, copy=False),
            gripper_closed=read(H5_GRIPPER_KEY).astype(bool, copy=False),
            action=read(H5_ACTION_KEY).astype(np.float32, copy=False),
            fps=info.fps,
            task=info.task,
            sensor_serials=dict(info.sensor_serials),
            tactile_color_order=info.tactile_color_order,
        )
