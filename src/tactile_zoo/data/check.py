"""Validate a folder of episode files before training (``tactile-zoo check-data DIR``).

Every file is read in full, so what would fail or silently degrade a run hours in is found in
one pass:

- **structure**: the file opens, the required datasets exist with their ranks and dtypes
  (uint8 frames), each stream's length matches ``/observations/qpos``, the root attributes
  have their types (:func:`~tactile_zoo.data.episode_reader.read_episode_info`);
- **frames**: every chunk of every camera and tactile stream decodes (a corrupt chunk names its
  dataset);
- **values**: state and actions are finite;
- **gripper signal**: the episode has both closed and open frames (gripper-gated sampling and
  CLIP-T draw from the closed ones);
- **blank frames**: the gripper stays open for the first ``num_background_frames`` frames,
  which the tactile pipeline averages into each sensor's background;
- **consistency**: cameras, sensors, frame shapes, state/action widths and fps agree with the
  folder's first episode.

Every file of the folder gets its verdict: a file that cannot be read (truncated, a damaged
object header, any :class:`~tactile_zoo.data.episode_reader.EpisodeFileError`, or an unforeseen error) is
one report line with its reason, and the check goes on to the next file. The functions return
reports; the CLI prints them (the library prints nothing).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import H5_ACTION_KEY, H5_GRIPPER_KEY, H5_QPOS_KEY, PARTIAL_SUFFIX
from ..validation import background_contact_message
from .episode_reader import (
    EpisodeFileError,
    EpisodeInfo,
    episode_read_errors,
    open_episode,
    read_episode_info,
    read_step_arrays,
    stream_keys,
)
from .hdf5 import list_episodes

logger = logging.getLogger(__name__)

# Frames decoded per read while checking a stream (chunks are one frame each).
_FRAMES_PER_READ = 64


@dataclass
class EpisodeReport:
    """What :func:`check_episode` found in one file.

    Attributes:
        path: The file.
        info: Its metadata, or ``None`` when it could not be read.
        problems: One line per problem; empty when the episode is fine.
        summary: Frames, streams and gripper statistics, for the report line.
    """

    path: Path
    info: EpisodeInfo | None = None
    problems: list[str] = field(default_factory=list)
    summary: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass
class FolderReport:
    """What :func:`check_folder` found.

    Attributes:
        root: The folder.
        episodes: One report per ``*.hdf5`` file, in name order.
        problems: Problems of the folder as a whole (no episodes at all).
        unfinished: ``.partial`` files of interrupted recordings (never read as episodes).
    """

    root: Path
    episodes: list[EpisodeReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    unfinished: list[Path] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and all(e.ok for e in self.episodes)


def _shape_text(shapes: Mapping[str, tuple[int, ...]]) -> str:
    return ", ".join(f"{n} {'x'.join(str(v) for v in s[:2])}" for n, s in shapes.items()) or "-"


def _check_frames(path: Path, info: EpisodeInfo, report: EpisodeReport) -> np.ndarray:
    """Decode every frame; read the per-step arrays; return the gripper flags."""
    with open_episode(path) as f:
        for key in stream_keys(info):
            try:
                with episode_read_errors(path, key):
                    ds = f[key]
                    for start in range(0, info.num_frames, _FRAMES_PER_READ):
                        ds[start : start + _FRAMES_PER_READ]
            except EpisodeFileError as err:
                report.problems.append(f"/{key}: {err.reason}")
        qpos, action, gripper = read_step_arrays(f, path)
    for key, values in ((H5_QPOS_KEY, qpos), (H5_ACTION_KEY, action)):
        bad = int((~np.isfinite(values)).sum())
        if bad:
            report.problems.append(f"/{key}: {bad} NaN/inf values")
    return gripper


def _check_gripper(gripper: np.ndarray, num_background_frames: int, report: EpisodeReport) -> str:
    closed = np.flatnonzero(gripper)
    if len(closed) == 0:
        report.problems.append(
            "the gripper never closes: no contact frames for gripper-gated sampling or CLIP-T "
            f"(is /{H5_GRIPPER_KEY} recorded?)"
        )
        return "gripper never closed"
    if len(closed) == len(gripper):
        report.problems.append("the gripper never opens: no blank tactile frames at all")
    n = num_background_frames
    if len(gripper) < n:
        report.problems.append(
            f"only {len(gripper)} frames, fewer than num_background_frames={n} averaged into "
            "the tactile background"
        )
    elif (message := background_contact_message(gripper, n, "tactile background")) is not None:
        report.problems.append(message)
    return f"gripper closed {100 * len(closed) / len(gripper):.0f}% (first at {closed[0]})"


def check_episode(
    path: str | Path, *, num_background_frames: int, read_frames: bool = True
) -> EpisodeReport:
    """Check one episode file (see the module docstring); never raises for a bad file.

    Args:
        path: The ``.hdf5`` file.
        num_background_frames: Leading frames the tactile pipeline averages into the
            background (``tactile_zoo.transforms.DEFAULT_NUM_BACKGROUND_FRAMES`` unless the
            run sets another).
        read_frames: Decode every camera and tactile frame (slow on large folders, and the
            only way to find a corrupt chunk).
    """
    if isinstance(num_background_frames, bool) or num_background_frames < 1:
        raise ValueError(f"num_background_frames must be >= 1, got {num_background_frames!r}")
    report = EpisodeReport(Path(path))
    try:
        report.info = info = read_episode_info(path)
        if read_frames:
            gripper = _check_frames(report.path, info, report)
        else:
            with open_episode(path) as f:
                gripper = read_step_arrays(f, report.path)[2]
    except EpisodeFileError as err:
        report.problems.append(f"[/{err.dataset}] {err.reason}" if err.dataset else err.reason)
        return report
    except Exception as err:  # noqa: BLE001 - one unforeseen failure must not hide the others
        logger.debug("checking %s failed", path, exc_info=True)
        report.info = None
        report.problems.append(f"cannot be checked ({type(err).__name__}: {err})")
        return report
    grip = _check_gripper(gripper, num_background_frames, report)
    report.summary = (
        f"{info.num_frames} frames, cameras {_shape_text(info.cameras)}, tactile "
        f"{_shape_text(info.tactile)}, {grip}"
    )
    return report


def _layout(info: EpisodeInfo) -> dict[str, object]:
    return {
        "cameras": info.cameras,
        "tactile sensors": info.tactile,
        "state_dim": info.state_dim,
        "action_dim": info.action_dim,
        "fps": info.fps,
        "tactile colour order": info.tactile_color_order,
    }


def check_folder(
    root: str | Path,
    *,
    num_background_frames: int,
    read_frames: bool = True,
) -> FolderReport:
    """Check every ``*.hdf5`` episode directly under ``root`` (see :func:`check_episode`),
    and that they agree with the first readable one on streams, shapes, widths and fps.

    Raises:
        FileNotFoundError: ``root`` is no folder.
    """
    root = Path(root)
    report = FolderReport(root)
    paths: Sequence[Path] = list_episodes(root)
    report.unfinished = sorted(root.glob(f"*{PARTIAL_SUFFIX}"))
    if not paths:
        report.problems.append(f"no episode files (*.hdf5) in {root}")
        return report
    reference: EpisodeReport | None = None
    for path in paths:
        episode = check_episode(
            path, num_background_frames=num_background_frames, read_frames=read_frames
        )
        if episode.info is not None:
            if reference is None or reference.info is None:
                reference = episode
            else:
                ours, theirs = _layout(episode.info), _layout(reference.info)
                episode.problems += [
                    f"{key} {ours[key]} differ from {reference.path.name}'s {theirs[key]}"
                    for key in ours
                    if ours[key] != theirs[key]
                ]
        report.episodes.append(episode)
    return report


def format_report(report: FolderReport) -> list[str]:
    """One line per episode (``ok`` or ``FAIL`` and what was found), then the summary."""
    lines = []
    for ep in report.episodes:
        detail = ep.summary if ep.ok else "; ".join(ep.problems)
        lines.append(f"{'ok  ' if ep.ok else 'FAIL'} {ep.path.name}: {detail}")
    lines += [f"FAIL {p}" for p in report.problems]
    if report.unfinished:
        names = ", ".join(p.name for p in report.unfinished)
        lines.append(f"note: unfinished recordings (ignored): {names}")
    bad = sum(not e.ok for e in report.episodes)
    lines.append(
        f"{len(report.episodes)} episode(s) in {report.root}: {len(report.episodes) - bad} ok, "
        f"{bad} with problems" + ("" if report.ok else " -> fix them before training")
    )
    return lines


__all__ = ["EpisodeReport", "FolderReport", "check_episode", "check_folder", "format_report"]
