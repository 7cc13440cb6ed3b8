"""Recording demonstrations from any :class:`Station` at a fixed rate, crash-safe.

:class:`Recorder` steps a station with an :class:`ActionSource` (teleoperation, a scripted
expert, a policy) and writes one episode file per demonstration through
:class:`~tactile_zoo.data.EpisodeWriter` (layout in :mod:`tactile_zoo.data.hdf5`). One control
step::

    tick = rate.wait()                       # fixed rate, no drift, no bursts after an overrun
    obs  = station.observe()                 # raw frames + host timestamps
    obs  = synchronize(obs, spec, now)       # buffered streams: frame nearest the step time
    ages = stream_ages(obs, spec, now)       # s, per stream
    action = guard.command(source(obs), obs.state, previous)   # rollout.safety: clamped
    station.apply(action)
    write the step (the clamped action) unless a stream is older than max_age_s and
    drop_stale is set

A finished episode is a closed ``episode_XXXXXX.hdf5``. An episode cut short by a device error
(any exception from the station or the source), Ctrl-C or any other failure is kept as
``episode_XXXXXX.hdf5.partial``, flagged ``interrupted`` with the reason
(:meth:`EpisodeWriter.keep_partial`), which dataset readers refuse; the station is asked to
hold. A device error or an unsafe measured state or action ends the episode (the returned
record says why); ``KeyboardInterrupt`` (SIGTERM and SIGHUP too, :mod:`tactile_zoo.signals`)
and errors of the recorder itself are re-raised after the partial file is kept. A full disk or a
write error holds the station and raises :class:`RecordingWriteError` (finished episodes are
untouched; a free-space reserve keeps HDF5 from meeting a full disk).
"""

from __future__ import annotations

import errno
import logging
import shutil
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from tqdm.auto import tqdm

from ..constants import (
    PARTIAL_SUFFIX,
    STATE_KEY,
)
from ..data.hdf5 import Compression, EpisodeWriter, episode_path
from ..signals import terminate_as_interrupt
from ..validation import check_positive_int
from .capture import next_episode_index, step_arrays
from .clock import Clock, MonotonicClock, RateLimiter, positive_float
from .safety import CommandGuard, InvalidActionError, UnsafeCommand
from .station import Observation, Station, check_observation, station_spec
from .sync import stream_ages, synchronize

logger = logging.getLogger(__name__)


@runtime_checkable
class ActionSource(Protocol):
    """Where a recorder's actions come from: teleoperation, a scripted expert, a policy.

    ``reset(obs)`` starts an episode with the station's first observation; ``source(obs)``
    returns the absolute ``(action_dim,)`` target for this step, in
    :attr:`StationSpec.action_names` order. A source may end an episode early through a
    ``done`` attribute: a bool, or a method returning one, read after every step.

    A source may also record another action than it executes: a ``label()`` method, called
    after each ``source(obs)``, returning the action to store for that step, or ``None`` to
    store the executed one. That is how noise is injected into demonstrations DART-style (the
    station executes a perturbed command, the file keeps the expert's correction): the label
    is checked and clamped by the same guard as the command, against the same state.
    """

    def reset(self, obs: Observation) -> None: ...

    def __call__(self, obs: Observation) -> np.ndarray: ...


@dataclass
class EpisodeRecord:
    """What :meth:`Recorder.record_episode` did.

    Attributes:
        path: The finished ``.hdf5`` file, the kept ``.hdf5.partial`` file of an interrupted
            episode, or ``None`` when no step was written.
        complete: Whether the episode finished and is a readable episode file.
        num_steps: Control steps stepped (written or dropped).
        flagged_steps: Steps (0-based) at which some stream was older than ``max_age_s``.
        dropped_steps: Flagged steps that were not written (``drop_stale``).
        ages: Stream name -> ``(num_steps,)`` age in s of its reading at each step (the time
            ``observe()`` returned minus the stream's host timestamp).
        interrupted_by: Why the episode ended early (the exception), ``None`` if it did not.
        num_written: Steps written to the file.
        skipped_ticks: Control ticks skipped because a step overran its period (the station,
            the source or the writer was slower than ``fps``): the episode's steps are then
            further apart than ``1 / fps``. Logged as a warning.
        clamped_steps: Steps (0-based) at which the source's action broke a safety invariant
            (limits, ``max_step``) and was clamped; the clamped command is what the station
            received and what the file stores. Logged as a warning.
    """

    path: Path | None
    complete: bool
    num_steps: int
    flagged_steps: list[int] = field(default_factory=list)
    dropped_steps: list[int] = field(default_factory=list)
    ages: dict[str, np.ndarray] = field(default_factory=dict)
    interrupted_by: str | None = None
    num_written: int = 0
    skipped_ticks: int = 0
    clamped_steps: list[int] = field(default_factory=list)

    def max_age(self) -> dict[str, float]:
        """Stream -> its largest age in s over the episode (``nan`` for an empty episode)."""
        return {s: float(a.max()) if a.size else float("nan") for s, a in self.ages.items()}


class _DeviceFailure(Exception):
    """An exception from the station or the action source, carried out of the step loop."""

    def __init__(self, where: str, err: Exception) -> None:
        super().__init__(f"{where}: {type(err).__name__}: {err}")
        self.err = err


def _device(where: str, fn: Any, *args: Any) -> Any:
    try:
        return fn(*args)
    except Exception as err:  # a device error, whatever the adapter raises
        raise _DeviceFailure(where, err) from err


def _label(source: object) -> Any:
    label = getattr(source, "label", None)
    return label() if callable(label) else None


def _is_done(source: object) -> bool:
    done = getattr(source, "done", False)
    return bool(done() if callable(done) else done)


#: The recorder stops an episode (kept as partial) when its disk has less free space than
#: this many steps' bytes, and never less than _MIN_RESERVE_BYTES (Recorder min_free_bytes):
#: HDF5 must still be able to write its cached chunks and metadata when it closes the file.
_RESERVE_STEPS = 8
_MIN_RESERVE_BYTES = 1 << 20


class RecordingWriteError(OSError):
    """Writing an episode failed or would fill the disk; the station was held.

    Raised by :meth:`Recorder.record_episode` (and :meth:`Recorder.record_episodes`) on a
    full disk (the free space fell below the recorder's reserve, ``errno`` ``ENOSPC``) or any
    write error of the episode file (its ``OSError`` is the ``__cause__``). Finished episodes
    are untouched; the unfinished one is kept as ``.hdf5.partial`` and flagged
    ``interrupted`` when the disk still allows it (a ``.partial`` file is never listed as an
    episode either way).

    Attributes:
        path: The unfinished episode's file.
        free_bytes: Free space on its disk when the error was raised (``None``: unknown).
        record: The :class:`EpisodeRecord` of the unfinished episode.
        records: From :meth:`Recorder.record_episodes`: every episode of the call, the
            unfinished one last.
    """

    def __init__(self, path: Path, free_bytes: int | None, detail: str) -> None:
        free = "unknown" if free_bytes is None else f"{free_bytes} bytes"
        super().__init__(f"{path}: {detail} (free space on its disk: {free})")
        self.errno = errno.ENOSPC if "free" in detail or "No space" in detail else None
        self.path = path
        self.free_bytes = free_bytes
        self.record: EpisodeRecord | None = None
        self.records: list[EpisodeRecord] = []


def _free_bytes(path: Path) -> int | None:
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def _write(what: str, fn: Any, path: Path, *args: Any) -> Any:
    """``fn(*args)``, an ``OSError`` of the writer turned into :class:`RecordingWriteError`."""
    try:
        return fn(*args)
    except RecordingWriteError:
        raise
    except OSError as err:
        raise RecordingWriteError(path, _free_bytes(path.parent), f"{what}: {err}") from err


def _step_bytes(spec: Any) -> int:
    """Bytes one step adds to an episode file (frames raw, vectors as float32)."""
    frames = sum(int(np.prod(s)) for s in (*spec.cameras.values(), *spec.tactile.values()))
    return frames + 4 * (spec.state_dim + spec.action_dim) + 1


class Recorder:
    """Record episodes from ``station`` into the folder ``root`` (see the module docstring).

    Args:
        station: The robot, simulator or fake.
        root: Episode folder (created if missing).
        task: Task name stored in each file.
        fps: Recording and stepping rate in Hz; default ``station.spec.control_hz``.
        max_age_s: A step is flagged when a stream's reading is older than this (s).
        drop_stale: Leave flagged steps out of the file (they are still stepped and reported).
        sensor_serials: Tactile sensor -> serial, stored in each file; default
            ``station.spec.extras["sensor_serials"]`` when present.
        compression: ``None`` (default: raw frames), ``"gzip"`` (level 1) or ``"lzf"``.
            Raw because deflate may not fit in a control step: on the shared 2-core
            development machine under load, four noisy synthetic 240x320 / 320x240 frames per
            step took about 120 ms with gzip and 70 ms with lzf (HDF5 compresses when a chunk
            leaves its cache, partly at close), 11 ms raw, and a full-size recording at 30 Hz
            ran at 6 Hz with gzip (real DIGIT frames at a quiet moment: 4-5 ms per frame,
            docs/data.md). Compress
            finished files afterwards: :func:`tactile_zoo.data.compress_episode` or
            ``tactile-zoo compress-episodes DIR``.
        clock: Time source; default the station's ``clock`` attribute if it has one (fakes and
            simulators), else the host's monotonic clock (the clock of the stream timestamps).
        min_free_bytes: Free space the episode folder's disk must keep: below it the episode
            stops (kept as partial, the station held) with a :class:`RecordingWriteError`
            before HDF5 meets a full disk (a failed HDF5 close leaves the library in a state
            that crashes the process). Default: 8 steps' bytes, at least 1 MiB.

    Every command passes :class:`~tactile_zoo.rollout.safety.CommandGuard`: an action of the
    wrong shape or dtype or a non-finite one interrupts the episode (nothing applied), as a
    non-finite or out-of-range measured state does (the station is held); a finite action
    beyond the limits or more than ``max_step`` from the measured state or the previous
    command is clamped, and the clamped command is both applied and stored
    (:attr:`EpisodeRecord.clamped_steps`): the file holds what the station received.
    """

    def __init__(
        self,
        station: Station,
        root: str | Path,
        *,
        task: str = "",
        fps: float | None = None,
        max_age_s: float = 0.1,
        drop_stale: bool = True,
        sensor_serials: Mapping[str, str] | None = None,
        compression: Compression = None,
        clock: Clock | None = None,
        min_free_bytes: int | None = None,
    ) -> None:
        spec = station_spec(station)
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression must be 'gzip', 'lzf' or None, got {compression!r}")
        self.station = station
        self.spec = spec
        self.root = Path(root)
        self.task = str(task)
        self.fps = positive_float(spec.control_hz if fps is None else fps, "Recorder: fps")
        self.max_age_s = positive_float(max_age_s, "Recorder: max_age_s")
        self.drop_stale = bool(drop_stale)
        serials = (
            sensor_serials if sensor_serials is not None else spec.extras.get("sensor_serials")
        )
        self.sensor_serials = {str(k): str(v) for k, v in (serials or {}).items()}
        self.compression = compression
        self.clock: Clock = clock or getattr(station, "clock", None) or MonotonicClock()
        self.min_free_bytes = (
            None
            if min_free_bytes is None
            else check_positive_int(min_free_bytes, "Recorder: min_free_bytes")
        )
        #: The safety invariants every command passes.
        self.guard = CommandGuard.from_spec(spec)

    def next_index(self) -> int:
        """One past the highest episode index in :attr:`root`, partial files included."""
        return next_episode_index(self.root)

    def _safe_hold(self) -> None:
        try:
            self.station.hold()
        except Exception:
            logger.exception("station.hold() failed after an interrupted recording")

    def _check_space(self, path: Path, step_bytes: int) -> None:
        """Raise :class:`RecordingWriteError` when the disk of :attr:`root` has less free space
        than the reserve: HDF5 must never meet a full disk (see :class:`RecordingWriteError`)."""
        reserve = (
            self.min_free_bytes
            if self.min_free_bytes is not None
            else max(_MIN_RESERVE_BYTES, _RESERVE_STEPS * step_bytes)
        )
        free = _free_bytes(self.root)
        if free is not None and free < reserve:
            raise RecordingWriteError(
                path,
                free,
                f"{free} bytes free, below the recorder's reserve of {reserve} bytes "
                "(Recorder min_free_bytes)",
            )

    def record_episode(
        self, source: ActionSource, num_steps: int, *, index: int | None = None
    ) -> EpisodeRecord:
        """Reset the station, then record up to ``num_steps`` control steps as one episode.

        Args:
            source: Gives the action of each step (see :class:`ActionSource`).
            num_steps: Steps to record; fewer when ``source.done`` turns true.
            index: Episode index (file ``episode_<index>.hdf5``); default :meth:`next_index`.

        Returns:
            An :class:`EpisodeRecord`; ``complete`` is false when a device error (an exception
            from the station or the source) or an unsafe measured state or action interrupted
            it.

        Raises:
            FileExistsError: the episode file (or its partial file) exists.
            RecordingWriteError: the disk is (nearly) full or a write failed; the station is
                held, finished episodes are untouched, this one is kept as partial if the disk
                allows.
            KeyboardInterrupt: re-raised after keeping the partial file and holding (SIGTERM
                and SIGHUP raise it too, :func:`~tactile_zoo.signals.terminate_as_interrupt`).
        """
        check_positive_int(num_steps, "record_episode: num_steps")
        with terminate_as_interrupt():
            return self._record_episode(source, num_steps, index)

    def _record_episode(
        self, source: ActionSource, num_steps: int, index: int | None
    ) -> EpisodeRecord:
        # Every way out (unsafe state, device failure, write failure, Ctrl-C) holds the
        # station first; the ordering of those exits is read here, the steps in _Take.
        take = self._start_take(self.next_index() if index is None else index)
        record, writer, partial = take.record, take.writer, take.partial
        try:
            try:
                first = _device("station.reset()", self.station.reset)
                _device("source.reset()", source.reset, first)
                previous: np.ndarray | None = None
                for step in range(num_steps):
                    previous = take.step(source, step, previous)
                    if _is_done(source):
                        break
            except UnsafeCommand as unsafe:
                reason = unsafe.at_step(record.num_steps)
                logger.error("recording of %s interrupted, holding: %s", take.path.name, reason)
                self._safe_hold()
                return take.finish(reason)
            except _DeviceFailure as failure:
                logger.error("recording of %s interrupted: %s", take.path.name, failure)
                self._safe_hold()
                return take.finish(str(failure))
            return take.finish(None)
        except RecordingWriteError as err:
            # Hold first: the station must not keep tracking the last target while the
            # writer's failure is sorted out.
            self._safe_hold()
            logger.error("recording of %s stopped: %s", take.path.name, err)
            record.num_written = len(writer)
            record.interrupted_by = str(err)
            if not writer.closed:
                try:
                    record.path = writer.keep_partial(f"{type(err).__name__}: {err}")
                except Exception:
                    logger.exception("could not flag %s as interrupted", partial)
            if record.path is None and partial.exists():
                record.path = partial
            err.record = record
            raise
        except BaseException as err:
            self._safe_hold()
            if not writer.closed:
                try:
                    take.finish(f"{type(err).__name__}: {err}".rstrip(": "))
                except RecordingWriteError:
                    logger.exception("could not keep the interrupted episode %s", partial)
            raise

    def _start_take(self, index: int) -> _Take:
        """The episode file of ``index`` opened for writing (neither it nor its ``.partial``
        may exist); a failure to create it holds the station and raises."""
        path = episode_path(self.root, index)
        partial = path.with_name(path.name + PARTIAL_SUFFIX)
        for p in (path, partial):
            if p.exists():
                raise FileExistsError(f"{p} exists; record under another index or move it away")
        spec = self.spec
        self.root.mkdir(parents=True, exist_ok=True)
        try:
            self._check_space(partial, _step_bytes(spec))
            writer: EpisodeWriter = _write(
                "creating the file",
                lambda: EpisodeWriter(
                    path,
                    fps=self.fps,
                    task=self.task,
                    sensor_serials=self.sensor_serials,
                    tactile_color_order=spec.tactile_color_order,  # type: ignore[arg-type]
                    compression=self.compression,
                ),
                partial,
            )
        except RecordingWriteError:
            self._safe_hold()  # the station still tracks the last episode's last command
            raise
        return _Take(self, path, partial, writer)

    def _append(self, writer: EpisodeWriter, obs: Observation, action: np.ndarray) -> None:
        writer.append(**step_arrays(self.spec, obs), action=action)

    def record_episodes(
        self, source: ActionSource, num_episodes: int, num_steps: int
    ) -> list[EpisodeRecord]:
        """Record ``num_episodes`` episodes of up to ``num_steps`` steps in turn, with a
        progress bar on a terminal; stops after an interrupted episode (the device failed)."""
        check_positive_int(num_episodes, "record_episodes: num_episodes")
        records: list[EpisodeRecord] = []
        bar = tqdm(range(num_episodes), desc="episodes", unit="ep", disable=not sys.stderr.isatty())
        in_episode = False  # record_episode holds the station itself
        # Between episodes too: a SIGTERM there must still hold the station.
        with terminate_as_interrupt():
            try:
                for _ in bar:
                    in_episode = True
                    rec = self.record_episode(source, num_steps)
                    in_episode = False
                    records.append(rec)
                    bar.set_postfix(flagged=len(rec.flagged_steps), dropped=len(rec.dropped_steps))
                    if not rec.complete:
                        logger.error(
                            "stopping after an interrupted episode: %s", rec.interrupted_by
                        )
                        break
            except RecordingWriteError as err:
                err.records = [*records, *([err.record] if err.record is not None else [])]
                raise
            except BaseException:
                if not in_episode:
                    self._safe_hold()
                raise
            finally:
                bar.close()
        return records


class _Take:
    """One episode being recorded: its file, rate limiter, stream ages and record."""

    def __init__(
        self, recorder: Recorder, path: Path, partial: Path, writer: EpisodeWriter
    ) -> None:
        self.recorder, self.path, self.partial, self.writer = recorder, path, partial, writer
        self.rate = RateLimiter(recorder.fps, recorder.clock)
        self.ages: dict[str, list[float]] = {s: [] for s in recorder.spec.streams()}
        self.record = EpisodeRecord(path=None, complete=False, num_steps=0)
        self.step_bytes = _step_bytes(recorder.spec)

    def step(self, source: ActionSource, step: int, previous: np.ndarray | None) -> np.ndarray:
        """One control step: observe, check the state, command the guarded action, write the
        step (unless stale and dropped); returns the command sent."""
        rec, record = self.recorder, self.record
        spec = rec.spec
        self.rate.wait()
        raw = _device("station.observe()", rec.station.observe)
        now = rec.clock.now_ns()
        obs = synchronize(raw, spec, now)
        check_observation(obs, spec)
        step_ages = stream_ages(obs, spec, now)
        state = obs[STATE_KEY]
        rec.guard.require_state(state)
        try:
            wanted = rec.guard.action(_device("source()", source, obs), "source()")
        except InvalidActionError as err:
            raise _DeviceFailure("source()", err) from err
        action = rec.guard.command(wanted, state, previous)
        _device("station.apply()", rec.station.apply, action)
        if not np.array_equal(action, wanted):
            record.clamped_steps.append(step)
        stored = action
        label = _device("source.label()", _label, source)
        if label is not None:
            try:
                stored = rec.guard.command(
                    rec.guard.action(label, "source.label()"), state, previous
                )
            except InvalidActionError as err:
                raise _DeviceFailure("source.label()", err) from err
        record.num_steps += 1
        for s, age in step_ages.items():
            self.ages[s].append(age)
        stale = max(step_ages.values()) > rec.max_age_s
        if stale:
            record.flagged_steps.append(step)
        if stale and rec.drop_stale:
            record.dropped_steps.append(step)
        else:
            rec._check_space(self.partial, self.step_bytes)
            _write("appending a step", rec._append, self.partial, self.writer, obs, stored)
        return action

    def finish(self, reason: str | None) -> EpisodeRecord:
        """Close the file (complete), abort it (no step written) or keep it as ``.partial``
        (``reason``: why the episode ended early); log what went wrong on the way."""
        record, writer, path = self.record, self.writer, self.path
        record.ages = {s: np.asarray(v, dtype=np.float64) for s, v in self.ages.items()}
        record.num_written = len(writer)
        record.interrupted_by = reason
        record.skipped_ticks = self.rate.skipped
        if self.rate.skipped:
            logger.warning(
                "%s: %d control ticks skipped over %d steps: the loop ran slower than "
                "%g Hz (station, action source or writer too slow)",
                path.name,
                self.rate.skipped,
                record.num_steps,
                self.rate.hz,
            )
        if reason is None and len(writer) > 0:
            record.path = _write("closing", writer.close, self.partial)
            record.complete = True
        elif reason is None:
            writer.abort()
            record.interrupted_by = f"no step written (all {record.num_steps} were stale)"
        else:
            record.path = _write(
                "keeping the partial file", writer.keep_partial, self.partial, reason
            )
        self._log_flags()
        return record

    def _log_flags(self) -> None:
        record, name = self.record, self.path.name
        if record.flagged_steps:
            logger.warning(
                "%s: %d of %d steps had a stream older than %.3f s (%d dropped)",
                name,
                len(record.flagged_steps),
                record.num_steps,
                self.recorder.max_age_s,
                len(record.dropped_steps),
            )
        if record.clamped_steps:
            logger.warning(
                "%s: the source's action was clamped to the station's limits / max_step at "
                "%d of %d steps (the clamped commands are stored)",
                name,
                len(record.clamped_steps),
                record.num_steps,
            )
