"""LeRobot v3 datasets -> tactile_zoo episode files (one HDF5 file per episode).

A LeRobot v3.0 dataset (LeRobot >= 0.4) packs several episodes into each data and video file::

    meta/info.json          codebase_version "v3.0", fps, features (dtype, shape, names),
                            data_path and video_path templates (chunk-XXX/file-YYY)
    meta/tasks.parquet      task string (the pandas index column) -> task_index
    meta/episodes/chunk-XXX/file-YYY.parquet
                            one row per episode: episode_index, tasks, length,
                            data/chunk_index, data/file_index, and per video key
                            videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp}
    data/chunk-XXX/file-YYY.parquet
                            the frames of several episodes: one column per feature (vectors as
                            fixed-size lists, ``image`` features as PNG bytes), timestamp,
                            frame_index, episode_index, index, task_index
    videos/<key>/chunk-XXX/file-YYY.mp4
                            episodes back to back; an episode's frame at ``timestamp`` is the
                            video frame at ``from_timestamp + timestamp``

:func:`import_lerobot` maps image features to cameras and named tactile streams, the state,
action and gripper-closed signal (a boolean column, or a threshold on a state entry) and the
task, and writes ``episode_<index>.hdf5`` files with :class:`~tactile_zoo.data.EpisodeWriter`,
one control step at a time (memory stays at one frame per stream). Parquet is read with
``pyarrow``, video with ``av`` (PyAV): ``pip install 'tactile-zoo[lerobot]'``.
"""

from __future__ import annotations

import importlib
import json
import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from tqdm import tqdm

from ..constants import ACTION_KEY, CAMERA_PREFIX, STATE_KEY
from ..hub.download import hub_repo_id, missing_path_message
from ..protocols import ColorOrder
from .hdf5 import EpisodeWriter, episode_path

logger = logging.getLogger(__name__)

INFO_PATH = "meta/info.json"
EPISODES_DIR = "meta/episodes"
TASKS_PATH = "meta/tasks.parquet"
#: LeRobot's default: a data timestamp must match a video frame to within this many seconds.
TOLERANCE_S = 1e-4
_IMAGE_DTYPES = ("video", "image")
_THRESHOLD = re.compile(r"^\s*(\d+)\s*:\s*([<>]?)\s*([-+0-9.eE]+)\s*$")


def _need(module: str) -> ModuleType:
    """Import a reader of the ``lerobot`` extra, or say how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(
            f"importing LeRobot datasets needs {module!r} (pyarrow reads the parquet files, av "
            "the mp4 videos): pip install 'tactile-zoo[lerobot]'"
        ) from err


@dataclass(frozen=True)
class GripperThreshold:
    """Gripper closed where ``state[:, index]`` is above (or, ``below=True``, under) ``value``.

    Attributes:
        index: State entry that measures the gripper.
        value: The threshold, in state units.
        below: Closed below the threshold instead of above it.
    """

    index: int
    value: float
    below: bool = False

    @classmethod
    def parse(cls, text: str) -> GripperThreshold:
        """``"INDEX:VALUE"`` (closed above), ``"INDEX:>VALUE"`` or ``"INDEX:<VALUE"``."""
        match = _THRESHOLD.match(str(text))
        if match is None:
            raise ValueError(
                f"gripper threshold: expected INDEX:VALUE, INDEX:>VALUE or INDEX:<VALUE "
                f"(e.g. '7:0.5'), got {text!r}"
            )
        try:
            value = float(match.group(3))
        except ValueError:
            raise ValueError(f"gripper threshold: {match.group(3)!r} is not a number") from None
        return cls(int(match.group(1)), value, below=match.group(2) == "<")

    def apply(self, state: np.ndarray) -> np.ndarray:
        column = state[:, self.index]
        return column < self.value if self.below else column > self.value


def _stream_name(key: str) -> str:
    return key[len(CAMERA_PREFIX) :] if key.startswith(CAMERA_PREFIX) else key.rsplit(".", 1)[-1]


def _named(keys: Mapping[str, str] | Sequence[str]) -> dict[str, str]:
    """``{feature key: stream name}`` from a mapping or ``"KEY"`` / ``"KEY=NAME"`` strings."""
    if isinstance(keys, Mapping):
        return {str(k): str(v) for k, v in keys.items()}
    out = {}
    for item in keys:
        key, _, name = str(item).partition("=")
        out[key] = name or _stream_name(key)
    return out


@dataclass
class _Dataset:
    """The metadata of a local LeRobot v3 dataset."""

    root: Path
    info: dict[str, Any]
    episodes: dict[int, dict[str, Any]]
    tasks: dict[int, str]

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        features: dict[str, dict[str, Any]] = self.info["features"]
        return features

    def describe(self) -> str:
        """What the dataset has, for error messages."""
        images = [k for k, f in self.features.items() if f.get("dtype") in _IMAGE_DTYPES]
        other = [
            f"{k} ({f.get('dtype')} {list(f.get('shape', []))})"
            for k, f in self.features.items()
            if f.get("dtype") not in _IMAGE_DTYPES
        ]
        return f"it has image streams {images} and columns {other}"

    def data_file(self, episode: Mapping[str, Any]) -> Path:
        return self.root / str(self.info["data_path"]).format(
            chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
        )

    def video_file(self, key: str, episode: Mapping[str, Any]) -> Path:
        return self.root / str(self.info["video_path"]).format(
            video_key=key,
            chunk_index=int(episode[f"videos/{key}/chunk_index"]),
            file_index=int(episode[f"videos/{key}/file_index"]),
        )


def _read_dataset(root: Path) -> _Dataset:
    pq = _need("pyarrow.parquet")
    info_path = root / INFO_PATH
    if not info_path.is_file():
        raise FileNotFoundError(
            f"{root} is not a LeRobot dataset: {INFO_PATH} is missing (a v3 dataset has "
            f"{INFO_PATH}, {EPISODES_DIR}/, data/ and videos/)"
        )
    info = json.loads(info_path.read_text())
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3."):
        raise ValueError(
            f"{root} is a LeRobot {version} dataset; tactile_zoo reads v3.x (convert it with "
            "LeRobot's `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30`)"
        )
    episodes: dict[int, dict[str, Any]] = {}
    for path in sorted((root / EPISODES_DIR).glob("*/*.parquet")):
        table = pq.read_table(path)
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        for row in table.select(keep).to_pylist():
            episodes[int(row["episode_index"])] = row
    if not episodes:
        raise FileNotFoundError(f"{root}: no episode metadata under {EPISODES_DIR}/")
    tasks: dict[int, str] = {}
    if (root / TASKS_PATH).is_file():
        table = pq.read_table(root / TASKS_PATH)
        # pandas writes the task string as the index: a column named "task" or the index column
        # its metadata names.
        meta = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}"))
        index_cols = [c for c in meta.get("index_columns", []) if isinstance(c, str)]
        name: str | None = "task" if "task" in table.column_names else None
        name = name or next(iter(index_cols), None)
        if name is not None and "task_index" in table.column_names:
            for text, index in zip(
                table.column(name).to_pylist(), table.column("task_index").to_pylist(), strict=True
            ):
                tasks[int(index)] = str(text)
    return _Dataset(root, info, dict(sorted(episodes.items())), tasks)


def _local_root(root_or_repo: str | Path, revision: str | None, keys: Sequence[str] | None) -> Path:
    """The dataset folder; a hub dataset id is downloaded (the video folders of ``keys`` only,
    every video with ``None``)."""
    repo = hub_repo_id(root_or_repo)
    if repo is None:
        root = Path(root_or_repo).expanduser()
        if not root.is_dir():
            raise FileNotFoundError(missing_path_message(root_or_repo))
        return root
    from huggingface_hub import snapshot_download

    videos = ["videos/**/*"] if keys is None else [f"videos/{k}/**/*" for k in keys]
    patterns = ["meta/*", "meta/**/*", "data/**/*", *videos]
    try:
        local = snapshot_download(
            repo, repo_type="dataset", revision=revision, allow_patterns=patterns
        )
    except Exception as err:  # huggingface_hub raises several unrelated types (offline, 404)
        raise FileNotFoundError(
            f"could not get the hub dataset {repo!r} (revision {revision or 'main'}): "
            f"{type(err).__name__}: {err}"
        ) from err
    return Path(local)


# --------------------------------------------------------------------------- columns and frames


def _vectors(table: Any, key: str, n: int) -> np.ndarray:
    """A feature column as ``(n, dim)`` (fixed-size lists) or ``(n,)`` (scalars) numpy."""
    column = table.column(key).combine_chunks()
    if hasattr(column, "flatten") and hasattr(column.type, "list_size"):
        return np.asarray(column.flatten().to_numpy(zero_copy_only=False)).reshape(n, -1)
    return np.asarray(column.to_numpy(zero_copy_only=False))


def _video_frames(
    path: Path, start: float, timestamps: np.ndarray, key: str, tolerance: float
) -> Iterator[np.ndarray]:
    """The RGB frames ``(H, W, 3)`` of ``path`` at ``start + timestamps``, decoded once forward
    from the keyframe before ``start``."""
    av = _need("av")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        container.seek(max(int(start / stream.time_base), 0), stream=stream, backward=True)
        decoded = container.decode(stream)
        for query in start + timestamps.astype(np.float64):
            for frame in decoded:
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                if t < query - tolerance:
                    continue
                if t > query + tolerance:
                    raise ValueError(
                        f"{path}: no frame of {key!r} at {query:.6f} s (the next one is at "
                        f"{t:.6f} s; tolerance {tolerance} s): video and data timestamps disagree"
                    )
                yield frame.to_ndarray(format="rgb24")
                break
            else:
                raise ValueError(f"{path}: the video of {key!r} ends before {query:.6f} s")


def _image_frames(column: list[Any], root: Path, key: str) -> Iterator[np.ndarray]:
    """RGB frames from an ``image`` feature column (PNG bytes, or a path under ``root``)."""
    import cv2

    for cell in column:
        data = cell.get("bytes") if isinstance(cell, Mapping) else None
        if data is None and isinstance(cell, Mapping) and cell.get("path"):
            data = (root / cell["path"]).read_bytes()
        image = (
            None if data is None else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        )
        if image is None:
            raise ValueError(f"{key}: a frame could not be decoded as an image")
        yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _checked(
    frames: Iterator[np.ndarray], key: str, shape: tuple[int, ...]
) -> Iterator[np.ndarray]:
    for frame in frames:
        if frame.shape != shape:
            raise ValueError(
                f"{key}: decoded a frame of shape {frame.shape}, info.json says {shape}"
            )
        yield frame


# --------------------------------------------------------------------------- import


def import_lerobot(  # noqa: PLR0913  the import-lerobot flags, keyword-only, one to one
    root_or_repo: str | Path,
    out: str | Path,
    *,
    tactile_keys: Mapping[str, str] | Sequence[str] = (),
    camera_keys: Sequence[str] | None = None,
    state_key: str = STATE_KEY,
    action_key: str = ACTION_KEY,
    gripper_key: str | None = None,
    gripper_threshold: GripperThreshold | str | None = None,
    task: str | None = None,
    episodes: Sequence[int] | None = None,
    tactile_color_order: ColorOrder = "RGB",
    revision: str | None = None,
    overwrite: bool = False,
    tolerance_s: float = TOLERANCE_S,
    progress: bool = True,
) -> list[Path]:
    """Convert a LeRobot v3 dataset into episode files ``out/episode_<index>.hdf5``.

    Args:
        root_or_repo: The dataset folder, or a hub dataset id ``org/name`` (downloaded with
            ``huggingface_hub``, only the streams asked for).
        out: Output folder.
        tactile_keys: Image features that are tactile streams: ``{key: sensor}``, or keys as
            ``"KEY"`` / ``"KEY=SENSOR"`` (the sensor name defaults to the key's last part,
            without ``observation.images.``).
        camera_keys: Image features that are cameras (``None``: every other image feature);
            named like tactile keys.
        state_key: The state column, ``(S,)`` per frame.
        action_key: The action column, ``(A,)`` per frame.
        gripper_key: A boolean (or 0/1) column that says when the gripper is closed.
        gripper_threshold: Or a threshold on a state entry: a :class:`GripperThreshold` or its
            text ``"INDEX:VALUE"`` (closed above), ``"INDEX:<VALUE"`` (closed below). With
            neither, the gripper counts as open throughout (logged).
        task: Task name written to every episode (default: the episode's LeRobot task(s),
            joined by ``"; "``).
        episodes: Episode indices to convert (default: all).
        tactile_color_order: Channel order of the decoded tactile frames as the sensor
            delivered them to LeRobot (decoding yields the pixel values as recorded).
        revision: Hub revision of a dataset id.
        overwrite: Replace existing episode files.
        tolerance_s: How far a video frame's time may be from a data timestamp.
        progress: Show a tqdm bar (on a terminal).

    Returns:
        The written files, in episode order.

    Raises:
        ValueError: a requested stream or column is missing (the message lists what the dataset
            has), the gripper column is not boolean, or video and data timestamps disagree.
        ImportError: ``pyarrow`` / ``av`` are not installed (the ``lerobot`` extra).
    """
    tactile = _named(tactile_keys)
    if gripper_key is not None and gripper_threshold is not None:
        raise ValueError("pass gripper_key or gripper_threshold, not both")
    threshold = (
        GripperThreshold.parse(gripper_threshold)
        if isinstance(gripper_threshold, str)
        else gripper_threshold
    )
    keys = None if camera_keys is None else [*tactile, *camera_keys]
    root = _local_root(root_or_repo, revision, keys)
    ds = _read_dataset(root)
    images = [k for k, f in ds.features.items() if f.get("dtype") in _IMAGE_DTYPES]
    cameras = _named(
        camera_keys if camera_keys is not None else [k for k in images if k not in tactile]
    )
    _check_request(ds, images, cameras, tactile, state_key, action_key, gripper_key, threshold)
    for kind, named in (("camera", cameras), ("tactile", tactile)):
        names = list(named.values())
        if len(set(names)) != len(names):
            raise ValueError(f"two {kind} streams get the same name: {named}")
    chosen = sorted(ds.episodes) if episodes is None else [int(e) for e in episodes]
    unknown = sorted(set(chosen) - set(ds.episodes))
    if unknown:
        raise ValueError(f"{root}: no episodes {unknown}; it has {sorted(ds.episodes)}")
    if gripper_key is None and threshold is None:
        logger.warning(
            "import_lerobot: no gripper signal given (gripper_key or gripper_threshold); the "
            "gripper counts as open in every frame"
        )
    targets = {index: episode_path(out, index) for index in chosen}
    existing = [p.name for p in targets.values() if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(
            f"{out} already has {existing}; pass overwrite=True (--overwrite) to replace them"
        )
    total = sum(int(ds.episodes[e]["length"]) for e in chosen)
    written = []
    with tqdm(
        total=total, unit="frame", desc="import-lerobot", disable=None if progress else True
    ) as bar:
        for index in chosen:
            written.append(
                _import_episode(
                    ds,
                    index,
                    targets[index],
                    cameras=cameras,
                    tactile=tactile,
                    columns=(state_key, action_key, gripper_key),
                    threshold=threshold,
                    task=task,
                    color_order=tactile_color_order,
                    overwrite=overwrite,
                    tolerance=tolerance_s,
                    bar=bar,
                )
            )
    logger.info("imported %d LeRobot episodes from %s into %s", len(written), root, out)
    return written


def _check_request(
    ds: _Dataset,
    images: list[str],
    cameras: Mapping[str, str],
    tactile: Mapping[str, str],
    state_key: str,
    action_key: str,
    gripper_key: str | None,
    threshold: GripperThreshold | None,
) -> None:
    missing = [f"image stream {k!r}" for k in (*cameras, *tactile) if k not in images]
    for key, what in ((state_key, "state"), (action_key, "action")):
        feature = ds.features.get(key)
        if feature is None or feature.get("dtype") in _IMAGE_DTYPES or len(feature["shape"]) != 1:
            missing.append(f"{what} vector {key!r}")
    if gripper_key is not None and gripper_key not in ds.features:
        missing.append(f"gripper column {gripper_key!r}")
    if missing:
        raise ValueError(f"LeRobot dataset {ds.root} has no {', '.join(missing)}; {ds.describe()}")
    overlap = sorted(set(cameras) & set(tactile))
    if overlap:
        raise ValueError(f"{overlap} are named both camera and tactile streams")
    state_dim = int(ds.features[state_key]["shape"][0])
    if threshold is not None and not 0 <= threshold.index < state_dim:
        raise ValueError(
            f"gripper threshold index {threshold.index} is outside the {state_dim}-D state "
            f"{state_key!r}"
        )


def _gripper(values: np.ndarray, key: str) -> np.ndarray:
    values = values.reshape(len(values), -1)
    if values.shape[1] != 1:
        raise ValueError(
            f"gripper column {key!r}: expected one value per frame, got {values.shape[1]}"
        )
    flat = values[:, 0]
    if flat.dtype != np.bool_ and not np.isin(flat, (0, 1)).all():
        other = flat[~np.isin(flat, (0, 1))][0]
        raise ValueError(
            f"gripper column {key!r} holds values other than 0/1 (e.g. {other}); for a "
            "measured gripper position use gripper_threshold (INDEX:VALUE on a state entry)"
        )
    return flat.astype(bool)


def _import_episode(
    ds: _Dataset,
    index: int,
    target: Path,
    *,
    cameras: Mapping[str, str],
    tactile: Mapping[str, str],
    columns: tuple[str, str, str | None],
    threshold: GripperThreshold | None,
    task: str | None,
    color_order: ColorOrder,
    overwrite: bool,
    tolerance: float,
    bar: Any,
) -> Path:
    pq, pc = _need("pyarrow.parquet"), _need("pyarrow.compute")
    meta = ds.episodes[index]
    state_key, action_key, gripper_key = columns
    wanted = [state_key, action_key, "timestamp", "frame_index", "episode_index", "task_index"]
    image_cols = [k for k in (*cameras, *tactile) if ds.features[k]["dtype"] == "image"]
    wanted += image_cols + ([gripper_key] if gripper_key else [])
    # The filter is pushed down to the parquet row groups: a file holds many episodes.
    table = pq.read_table(
        ds.data_file(meta),
        columns=list(dict.fromkeys(wanted)),
        filters=[("episode_index", "=", index)],
    )
    table = table.take(pc.sort_indices(table, sort_keys=[("frame_index", "ascending")]))
    n = table.num_rows
    frame_index = table.column("frame_index").to_numpy()
    if n != int(meta["length"]) or not np.array_equal(frame_index, np.arange(n)):
        raise ValueError(
            f"{ds.data_file(meta)}: episode {index} has {n} rows with frame_index "
            f"{frame_index[:3].tolist()}..., its metadata says {meta['length']} frames 0..T-1"
        )
    state = _vectors(table, state_key, n).astype(np.float32)
    action = _vectors(table, action_key, n).astype(np.float32)
    if gripper_key is not None:
        closed = _gripper(_vectors(table, gripper_key, n), gripper_key)
    elif threshold is not None:
        closed = threshold.apply(state)
    else:
        closed = np.zeros(n, dtype=bool)
    timestamps = table.column("timestamp").to_numpy()
    streams: dict[str, Iterator[np.ndarray]] = {}
    for key in (*cameras, *tactile):
        feature = ds.features[key]
        shape = tuple(int(s) for s in feature["shape"])
        if feature["dtype"] == "video":
            start = float(meta[f"videos/{key}/from_timestamp"])
            frames = _video_frames(ds.video_file(key, meta), start, timestamps, key, tolerance)
        else:
            frames = _image_frames(table.column(key).to_pylist(), ds.root, key)
        streams[key] = _checked(frames, key, shape)
    if task is None:
        names = meta.get("tasks") or [
            ds.tasks.get(int(t), "") for t in dict.fromkeys(table.column("task_index").to_pylist())
        ]
        task = "; ".join(str(t) for t in names)
    with EpisodeWriter(
        target,
        fps=float(ds.info["fps"]),
        task=task,
        tactile_color_order=color_order,
        overwrite=overwrite,
    ) as writer:
        for t in range(n):
            step = {key: next(it) for key, it in streams.items()}
            writer.append(
                images={name: step[key] for key, name in cameras.items()},
                tactile={name: step[key] for key, name in tactile.items()},
                qpos=state[t],
                gripper_closed=bool(closed[t]),
                action=action[t],
            )
            bar.update(1)
    return target


__all__ = ["GripperThreshold", "import_lerobot"]
