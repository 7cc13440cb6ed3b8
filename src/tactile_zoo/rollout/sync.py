"""Stream synchronisation by host timestamp and per-stream ages.

A station usually delivers one newest frame per stream, with its host timestamp
(``timestamp.<stream>``, ns). A station may instead deliver a short buffer of recent frames per
stream, ``(K, H, W, 3)`` with ``K`` timestamps; :func:`synchronize` then keeps, for each stream,
the frame nearest the control step's time (:func:`nearest_frame`), so the streams of one step
were taken as close together as the devices allow. :func:`stream_ages` says how old each
stream's reading is at the step time; a recorder flags (and may drop) steps whose ages exceed a
bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, TACTILE_PREFIX
from .clock import NS_PER_S
from .station import Observation, StationSpec, timestamp_key


def nearest_index(timestamps: Sequence[int] | np.ndarray, t: int) -> int:
    """Index of the timestamp nearest ``t`` (all ns); the earlier one on a tie.

    Raises:
        ValueError: ``timestamps`` is empty or not 1-D.
    """
    ts = np.asarray(timestamps, dtype=np.int64)
    if ts.ndim != 1 or ts.size == 0:
        raise ValueError(f"timestamps: expected a non-empty 1-D sequence, got shape {ts.shape}")
    # int64 differences: host ns timestamps are far below 2**62, so no overflow.
    return int(np.argmin(np.abs(ts - np.int64(t))))


def nearest_frame(
    frames: Sequence[Any] | np.ndarray, timestamps: Sequence[int] | np.ndarray, t: int
) -> Any:
    """The frame whose host timestamp is nearest ``t`` (ns); the earlier one on a tie.

    Args:
        frames: ``K`` frames (a sequence, or an array ``(K, ...)``).
        timestamps: ``(K,)`` host timestamps in ns, one per frame, in any order.
        t: The time to match, ns.

    Raises:
        ValueError: empty input, or as many frames as timestamps were not given.
    """
    if len(frames) != len(timestamps):
        raise ValueError(
            f"nearest_frame: {len(frames)} frames but {len(timestamps)} timestamps (one each)"
        )
    return frames[nearest_index(timestamps, t)]


def _frame_streams(spec: StationSpec) -> list[tuple[str, str]]:
    """``(observation key, stream name)`` of every camera and tactile stream."""
    return [(CAMERA_PREFIX + c, f"images.{c}") for c in spec.cameras] + [
        (TACTILE_PREFIX + s, f"tactile.{s}") for s in spec.tactile
    ]


def synchronize(obs: Observation, spec: StationSpec, t_ns: int) -> dict[str, Any]:
    """One frame per stream: buffered streams ``(K, H, W, 3)`` with ``K`` timestamps are
    reduced to the frame nearest ``t_ns`` (and its timestamp); single frames pass through.

    Returns a new dict; ``obs`` is not modified.
    """
    out = dict(obs)
    for key, stream in _frame_streams(spec):
        frames = obs.get(key)
        ts_key = timestamp_key(stream)
        if frames is None or ts_key not in obs:
            continue
        ts = np.asarray(obs[ts_key])
        if getattr(frames, "ndim", 0) == 4 or ts.ndim == 1:
            if ts.ndim != 1 or len(ts) != len(frames):
                raise ValueError(
                    f"{key}: a buffer of {len(frames)} frames needs as many timestamps in "
                    f"{ts_key}, got shape {ts.shape}"
                )
            i = nearest_index(ts, t_ns)
            out[key] = frames[i]
            out[ts_key] = int(ts[i])
    return out


def stream_ages(obs: Observation, spec: StationSpec, t_ns: int) -> dict[str, float]:
    """Age in seconds of each stream of ``spec`` at ``t_ns``: ``(t_ns - timestamp) / 1e9``.

    Negative when a stream is stamped after ``t_ns`` (a clock mismatch a station should not
    produce). Raises ``KeyError`` naming a missing ``timestamp.<stream>``.
    """
    ages: dict[str, float] = {}
    for stream in spec.streams():
        key = timestamp_key(stream)
        if key not in obs:
            raise KeyError(f"observation has no {key!r} (host ns timestamp of {stream})")
        ages[stream] = (int(t_ns) - int(obs[key])) / NS_PER_S
    return ages
