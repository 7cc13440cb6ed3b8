"""On-disk episode format: one HDF5 file per demonstration (ACT's layout, extended).

Layout of ``episode_000000.hdf5`` (``T`` control steps)::

    /observations/images/<camera>     (T, H, W, 3) uint8 RGB        chunks (1, H, W, 3)
    /observations/tactile/<sensor>    (T, H, W, 3) uint8 raw frames  chunks (1, H, W, 3)
    /observations/qpos                (T, state_dim) float32
    /observations/gripper_closed      (T,) bool
    /action                           (T, action_dim) float32

Root attributes: ``format_version`` (int, ``constants.EPISODE_FORMAT_VERSION``), ``fps`` (Hz),
``task``, ``num_frames``, ``cameras`` and ``tactile_sensors`` (JSON lists, the stream order),
``sensor_serials`` (JSON object sensor -> serial), ``tactile_color_order`` (``"BGR"`` for
digit-interface frames), ``sim`` (``False``; ACT's readers expect it). Every tactile dataset also
carries its own ``serial`` and ``color_order`` attributes, every camera dataset
``color_order = "RGB"``.

Image streams are chunked one frame per chunk, so a dataset reader that needs frame ``t``
decompresses exactly that frame; all datasets are compressed (gzip level 1 by default: lossless,
within about 1.5% of level 4's size on real DIGIT frames and faster to write, which matters for
a recorder writing four frames per 33 ms control step; ``"lzf"`` writes faster still but saves
little on sensor-noisy frames). ``docs/data.md`` lists measured bytes per frame.

A file is written under ``<name>.partial`` and renamed when complete, so a file with the
``.hdf5`` suffix is always a finished episode. A recording cut short (Ctrl-C, a device error)
can be kept for inspection with :meth:`EpisodeWriter.keep_partial`: it stays
``<name>.hdf5.partial`` with the root attributes ``interrupted = True`` and
``interrupted_by`` (the reason); :func:`list_episodes` never lists it and the readers refuse it
(:class:`EpisodeFileError`), even when renamed. A file that is truncated, corrupt or not in this
layout raises :class:`EpisodeFileError` naming the file (and the dataset inside it) when its
metadata is read, i.e. when a dataset is built on it; ``tactile-zoo check-data DIR``
(:mod:`tactile_zoo.data.check`) reads every frame of a folder before a training run.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from ..constants import (
    EPISODE_FORMAT_VERSION,
    EPISODE_SUFFIX,
    H5_ACTION_KEY,
    H5_GRIPPER_KEY,
    H5_IMAGES_GROUP,
    H5_QPOS_KEY,
    H5_STAGES_ATTR,
    H5_TACTILE_GROUP,
    PARTIAL_SUFFIX,
)
from ..protocols import ColorOrder
from .episode import Episode
from .episode_reader import INTERRUPTED_ATTR, INTERRUPTED_BY_ATTR, read_episode

logger = logging.getLogger(__name__)

# Rows per chunk of the small per-step arrays: large enough that a whole episode's state is a few
# chunks (cheap to read for dataset statistics), small enough to grow step by step.
_VECTOR_CHUNK_ROWS = 256

Compression = Literal["gzip", "lzf"] | None


def _check_compression(compression: Compression, compression_opts: int | None) -> int | None:
    if compression not in ("gzip", "lzf", None):
        raise ValueError(f"compression must be 'gzip', 'lzf' or None, got {compression!r}")
    if compression != "gzip":
        return None
    level = 1 if compression_opts is None else int(compression_opts)
    if not 0 <= level <= 9:
        raise ValueError(f"gzip compression level must be in 0..9, got {compression_opts!r}")
    return level


def _partial_path(path: Path) -> Path:
    return path.with_name(path.name + PARTIAL_SUFFIX)


def _check_target(path: str | Path, overwrite: bool) -> Path:
    path = Path(path)
    if path.suffix != EPISODE_SUFFIX:
        raise ValueError(
            f"episode files end in {EPISODE_SUFFIX!r} (list_episodes looks for them), got {path}"
        )
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _write_attrs(
    f: h5py.File,
    *,
    fps: float,
    task: str,
    cameras: Sequence[str],
    sensors: Sequence[str],
    sensor_serials: Mapping[str, str],
    color_order: ColorOrder,
) -> None:
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if color_order not in ("RGB", "BGR"):
        raise ValueError(f"tactile_color_order must be 'RGB' or 'BGR', got {color_order!r}")
    unknown = sorted(set(sensor_serials) - set(sensors))
    if unknown:
        raise ValueError(
            f"sensor_serials names sensors {unknown} that have no tactile stream {list(sensors)}"
        )
    f.attrs["format_version"] = EPISODE_FORMAT_VERSION
    f.attrs["fps"] = float(fps)
    f.attrs["task"] = str(task)
    f.attrs["cameras"] = json.dumps(list(cameras))
    f.attrs["tactile_sensors"] = json.dumps(list(sensors))
    f.attrs["sensor_serials"] = json.dumps({k: str(v) for k, v in sensor_serials.items()})
    f.attrs["tactile_color_order"] = color_order
    f.attrs["sim"] = False


def _stream_kwargs(
    frame_shape: tuple[int, ...], compression: Compression, level: int | None
) -> dict[str, Any]:
    return {
        "chunks": (1, *frame_shape),
        "compression": compression,
        "compression_opts": level,
    }


def _vector_kwargs(dim: int, compression: Compression, level: int | None) -> dict[str, Any]:
    shape = (_VECTOR_CHUNK_ROWS,) if dim == 0 else (_VECTOR_CHUNK_ROWS, dim)
    # Byte shuffling groups the float32 exponents together, which is what gzip can compress.
    return {
        "chunks": shape,
        "compression": compression,
        "compression_opts": level,
        "shuffle": compression is not None,
    }


def _tag_streams(f: h5py.File, sensor_serials: Mapping[str, str], color_order: ColorOrder) -> None:
    for ds in f[H5_IMAGES_GROUP].values():
        ds.attrs["color_order"] = "RGB"
    for name, ds in f[H5_TACTILE_GROUP].items():
        ds.attrs["color_order"] = color_order
        ds.attrs["serial"] = str(sensor_serials.get(name, ""))


def write_episode(
    path: str | Path,
    episode: Episode,
    *,
    compression: Compression = "gzip",
    compression_opts: int | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``episode`` to one HDF5 file (layout in the module docstring) and return its path.

    Args:
        path: Target file, ending in ``.hdf5``.
        episode: The demonstration; its arrays are validated by :class:`Episode`.
        compression: ``"gzip"`` (default), ``"lzf"`` or ``None``; lossless either way.
        compression_opts: gzip level 0..9 (default 1).
        overwrite: Replace an existing file instead of raising ``FileExistsError``.
    """
    if not isinstance(episode, Episode):
        raise TypeError(
            f"episode: expected a tactile_zoo.data.Episode, got {type(episode).__name__}"
        )
    level = _check_compression(compression, compression_opts)
    path = _check_target(path, overwrite)
    partial = _partial_path(path)
    try:
        with h5py.File(partial, "w", track_order=True) as f:
            _write_attrs(
                f,
                fps=episode.fps,
                task=episode.task,
                cameras=list(episode.images),
                sensors=list(episode.tactile),
                sensor_serials=episode.sensor_serials,
                color_order=episode.tactile_color_order,
            )
            f.attrs["num_frames"] = len(episode)
            images = f.create_group(H5_IMAGES_GROUP, track_order=True)
            tactile = f.create_group(H5_TACTILE_GROUP, track_order=True)
            for group, streams in ((images, episode.images), (tactile, episode.tactile)):
                for name, frames in streams.items():
                    group.create_dataset(
                        name, data=frames, **_stream_kwargs(frames.shape[1:], compression, level)
                    )
            _tag_streams(f, episode.sensor_serials, episode.tactile_color_order)
            for key, arr, dtype in (
                (H5_QPOS_KEY, episode.qpos, np.float32),
                (H5_ACTION_KEY, episode.action, np.float32),
                (H5_GRIPPER_KEY, episode.gripper_closed, np.bool_),
            ):
                data = np.asarray(arr, dtype=dtype)
                kwargs = _vector_kwargs(data.shape[1] if data.ndim == 2 else 0, compression, level)
                kwargs["chunks"] = (min(len(data), _VECTOR_CHUNK_ROWS), *data.shape[1:])
                f.create_dataset(key, data=data, **kwargs)
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    logger.debug("wrote episode of %d steps to %s", len(episode), path)
    return path


# --------------------------------------------------------------------------- folders


def list_episodes(root: str | Path) -> list[Path]:
    """Episode files directly under ``root``, sorted by name (``*.hdf5``; partial files excluded)."""
    root = Path(root)
    if not root.is_dir():
        from ..validation import close_paths_hint

        raise FileNotFoundError(f"episode folder not found: {root}{close_paths_hint(root)}")
    return sorted(p for p in root.glob(f"*{EPISODE_SUFFIX}") if p.is_file())


def episode_path(root: str | Path, index: int) -> Path:
    """The conventional file name of episode ``index`` under ``root``: ``episode_000042.hdf5``."""
    if index < 0:
        raise ValueError(f"episode index must be >= 0, got {index}")
    return Path(root) / f"episode_{index:06d}{EPISODE_SUFFIX}"


def compress_episode(
    path: str | Path, *, compression: Compression = "gzip", compression_opts: int | None = None
) -> Path:
    """Rewrite a finished episode file with ``compression`` (lossless), in place.

    A recorder writes raw frames, since deflating four camera and DIGIT frames costs more than
    a 33 ms control step on a small CPU; this compresses a recording afterwards. The episode
    is read whole into memory and written through :func:`write_episode` (to ``.partial``,
    then renamed), so an interruption leaves the original file intact.
    """
    path = Path(path)
    episode = read_episode(path)
    return write_episode(
        path, episode, compression=compression, compression_opts=compression_opts, overwrite=True
    )


def annotate_stages(path: str | Path, stages: Mapping[str, bool]) -> None:
    """Store a simulated episode's stage outcomes (``{stage: reached}``) in its finished file
    (:func:`~tactile_zoo.data.episode_reader.read_episode_stages` reads them; viewers show
    them). :func:`compress_episode` rewrites the file without them: annotate after it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode file not found: {path}")
    with h5py.File(path, "r+") as f:
        f.attrs[H5_STAGES_ATTR] = json.dumps({str(k): bool(v) for k, v in stages.items()})


# --------------------------------------------------------------------------- step-by-step writer

# h5py objects of a file whose close failed (a full disk): HDF5 then holds it half-closed, and
# releasing its objects (or retrying the close) crashes the process (seen: SIGSEGV on a full
# tmpfs). They are kept here, never released, for the life of the process.
_UNCLOSABLE: list[object] = []


class EpisodeWriter:
    """Append one control step at a time to a new episode file (the hardware recorder's writer).

    The streams are created at the first :meth:`append` from the arrays it receives; later steps
    must bring the same cameras, sensors and shapes. The file lives under ``<path>.partial``
    until :meth:`close` renames it, so an interrupted recording never looks like an episode;
    leaving a ``with`` block through an exception discards it, unless :meth:`keep_partial` was
    called first (a recorder keeps what it got, flagged as interrupted).

    Example::

        with EpisodeWriter(episode_path(root, 3), fps=30, task="usb_c") as w:
            for step in recorder:
                w.append(images={"wrist": rgb}, tactile={"left": bgr}, qpos=q,
                         gripper_closed=closed, action=a)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        fps: float = 30.0,
        task: str = "",
        sensor_serials: Mapping[str, str] | None = None,
        tactile_color_order: ColorOrder = "BGR",
        compression: Compression = "gzip",
        compression_opts: int | None = None,
        overwrite: bool = False,
    ) -> None:
        self._level = _check_compression(compression, compression_opts)
        self._compression = compression
        self.path = _check_target(path, overwrite)
        self.fps = float(fps)
        self.task = task
        self.sensor_serials = dict(sensor_serials or {})
        self.tactile_color_order = tactile_color_order
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self._partial = _partial_path(self.path)
        self._file: h5py.File | None = h5py.File(self._partial, "w", track_order=True)
        self._streams: dict[str, h5py.Dataset] = {}
        self._length = 0
        self._kept = False

    def __len__(self) -> int:
        return self._length

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _create(
        self,
        images: Mapping[str, np.ndarray],
        tactile: Mapping[str, np.ndarray],
        state_dim: int,
        action_dim: int,
    ) -> None:
        assert self._file is not None
        f = self._file
        _write_attrs(
            f,
            fps=self.fps,
            task=self.task,
            cameras=list(images),
            sensors=list(tactile),
            sensor_serials=self.sensor_serials,
            color_order=self.tactile_color_order,
        )
        for group_key, streams in ((H5_IMAGES_GROUP, images), (H5_TACTILE_GROUP, tactile)):
            group = f.create_group(group_key, track_order=True)
            for name, frame in streams.items():
                self._streams[f"{group_key}/{name}"] = group.create_dataset(
                    name,
                    shape=(0, *frame.shape),
                    maxshape=(None, *frame.shape),
                    dtype=np.uint8,
                    **_stream_kwargs(frame.shape, self._compression, self._level),
                )
        _tag_streams(f, self.sensor_serials, self.tactile_color_order)
        for key, dim, dtype in (
            (H5_QPOS_KEY, state_dim, np.float32),
            (H5_ACTION_KEY, action_dim, np.float32),
            (H5_GRIPPER_KEY, 0, np.bool_),
        ):
            shape = (0,) if dim == 0 else (0, dim)
            self._streams[key] = f.create_dataset(
                key,
                shape=shape,
                maxshape=(None, *shape[1:]),
                dtype=dtype,
                **_vector_kwargs(dim, self._compression, self._level),
            )

    def append(
        self,
        *,
        images: Mapping[str, np.ndarray],
        tactile: Mapping[str, np.ndarray],
        qpos: np.ndarray,
        gripper_closed: bool,
        action: np.ndarray,
    ) -> None:
        """Append one step.

        Args:
            images: Camera name -> ``(H, W, 3)`` uint8 RGB frame.
            tactile: Sensor name -> ``(H, W, 3)`` uint8 raw frame in ``tactile_color_order``.
            qpos: ``(state_dim,)`` state.
            gripper_closed: Whether the gripper is closed.
            action: ``(action_dim,)`` commanded action.
        """
        if self._file is None:
            raise ValueError(f"EpisodeWriter for {self.path} is closed")
        qpos = np.asarray(qpos, dtype=np.float32)
        action = np.asarray(action, dtype=np.float32)
        if qpos.ndim != 1 or action.ndim != 1:
            raise ValueError(
                f"qpos and action: expected 1-D (state_dim,) and (action_dim,), got shapes "
                f"{qpos.shape} and {action.shape}"
            )
        for kind, streams in (("images", images), ("tactile", tactile)):
            for name, frame in streams.items():
                if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
                    raise TypeError(
                        f"{kind}[{name!r}]: expected a uint8 numpy array, got "
                        f"{getattr(frame, 'dtype', type(frame).__name__)}"
                    )
                if frame.ndim != 3 or frame.shape[-1] != 3:
                    raise ValueError(f"{kind}[{name!r}]: expected (H, W, 3), got {frame.shape}")
        if not np.isfinite(qpos).all() or not np.isfinite(action).all():
            raise ValueError("qpos and action must be finite (got NaN/inf)")
        if self._length == 0:
            self._create(images, tactile, len(qpos), len(action))
        values: dict[str, np.ndarray] = {f"{H5_IMAGES_GROUP}/{n}": v for n, v in images.items()}
        values.update({f"{H5_TACTILE_GROUP}/{n}": v for n, v in tactile.items()})
        values[H5_QPOS_KEY] = qpos
        values[H5_ACTION_KEY] = action
        values[H5_GRIPPER_KEY] = np.asarray(bool(gripper_closed))
        if set(values) != set(self._streams):
            raise ValueError(
                f"step {self._length}: expected streams {sorted(self._streams)}, got {sorted(values)}"
            )
        for key, value in values.items():
            ds = self._streams[key]
            if value.shape != ds.shape[1:]:
                raise ValueError(
                    f"step {self._length}: {key} expected shape {ds.shape[1:]}, got {value.shape}"
                )
        for key, value in values.items():
            ds = self._streams[key]
            ds.resize(self._length + 1, axis=0)
            ds[self._length] = value
        self._length += 1

    def close(self) -> Path:
        """Finish the file and rename it to its final ``.hdf5`` path; return that path."""
        if self._file is None:
            return self.path
        if self._length == 0:
            self.abort()
            raise ValueError(f"EpisodeWriter for {self.path}: no steps appended, nothing written")
        with self._closing_or_quarantine():
            self._file.attrs["num_frames"] = self._length
            self._file.close()
        self._file = None
        os.replace(self._partial, self.path)
        logger.debug("recorded episode of %d steps to %s", self._length, self.path)
        return self.path

    @property
    def closed(self) -> bool:
        """Whether the file was closed (finished, kept, aborted, or given up on a write
        error)."""
        return self._file is None

    @contextlib.contextmanager
    def _closing_or_quarantine(self) -> Iterator[None]:
        """On an ``OSError`` (a full disk) the file's h5py objects go to ``_UNCLOSABLE`` and
        the writer counts as closed; the error propagates. The partial file stays on disk."""
        try:
            yield
        except OSError:
            _UNCLOSABLE.append((self._file, list(self._streams.values())))
            self._streams = {}
            self._file = None
            self._kept = True  # never unlink what may be the only copy of the steps
            raise

    @property
    def partial_path(self) -> Path:
        """Where the file lives until :meth:`close` (``<path>.partial``)."""
        return self._partial

    def keep_partial(self, reason: str) -> Path | None:
        """Stop writing and keep what was appended as ``<path>.partial``, flagged as interrupted.

        The root attributes ``interrupted = True``, ``interrupted_by = reason`` and
        ``num_frames`` are written and the file is flushed and closed; it is never renamed to
        ``.hdf5``, so :func:`list_episodes` skips it and the readers refuse it. Returns the
        partial file, or ``None`` when nothing was appended (the empty file is removed) or the
        writer was already closed.
        """
        if self._file is None:
            return None
        if self._length == 0:
            self.abort()
            return None
        f = self._file
        with self._closing_or_quarantine():
            f.attrs["num_frames"] = self._length
            f.attrs[INTERRUPTED_ATTR] = True
            f.attrs[INTERRUPTED_BY_ATTR] = str(reason)
            f.flush()
            f.close()
        self._file = None
        self._kept = True
        logger.warning(
            "kept interrupted episode %s (%d steps): %s", self._partial, self._length, reason
        )
        return self._partial

    def abort(self) -> None:
        """Discard the partial file (not one kept by :meth:`keep_partial`)."""
        if self._kept:
            return
        if self._file is not None:
            with self._closing_or_quarantine():
                self._file.close()
            self._file = None
        if self._partial.exists():
            logger.warning(
                "discarding unfinished episode %s (%d steps)", self._partial, self._length
            )
            self._partial.unlink()


__all__ = [
    "EpisodeWriter",
    "compress_episode",
    "episode_path",
    "list_episodes",
    "write_episode",
]
