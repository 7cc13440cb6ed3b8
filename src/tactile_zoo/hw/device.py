"""The frame-device interface shared by every camera and tactile sensor, and its typed errors.

A :class:`FrameDevice` runs ONE reader thread per device from :meth:`~FrameDevice.connect` to
:meth:`~FrameDevice.disconnect`. The thread pulls frames from the SDK as fast as it delivers them
and keeps only the newest one, stamped with the host time of its arrival
(``time.monotonic_ns``): SDK queues (OpenCV's ``VideoCapture.read`` behind a DIGIT, a RealSense
frame queue) hand out the *oldest* buffered frame, which is stale by the time a 30 Hz control
loop asks. ``read`` waits for a frame newer than the last one it returned; ``read_latest``
returns the newest frame at once (waiting only until the first frame arrives).

If the reader thread dies (a sensor unplugged, a broken stream), it stores the exception and
every later ``read``/``read_latest`` raises :class:`DeviceReadError` chained to it.

Subclasses implement ``_open`` (acquire the SDK handle), ``_grab`` (block for one frame, return
``(image, device_ts)``) and ``_close``.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import ModuleType, TracebackType

import numpy as np

logger = logging.getLogger(__name__)

#: The extra that installs every hardware SDK.
HW_EXTRA = "tactile-zoo[hw]"


class DeviceError(RuntimeError):
    """Base of every device failure raised by :mod:`tactile_zoo.hw`."""


class DeviceNotFoundError(DeviceError):
    """No device with the requested serial (or file) is present."""


class DeviceNotConnectedError(DeviceError):
    """The device is used before :meth:`FrameDevice.connect` or after ``disconnect``."""


class FrameTimeoutError(DeviceError):
    """No (new) frame arrived within the timeout."""


class DeviceReadError(DeviceError):
    """The reader thread failed (unplugged sensor, broken stream); ``__cause__`` is the SDK's
    exception."""


def import_sdk(module: str, what: str) -> ModuleType:
    """Import a hardware SDK lazily; a missing one raises naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(
            f"{what} needs the Python package {module!r}: pip install '{HW_EXTRA}' "
            f"({type(err).__name__}: {err})"
        ) from err


@dataclass(frozen=True)
class Frame:
    """One frame of a device.

    Attributes:
        image: uint8 ``(H, W, 3)`` in :attr:`color_order`, owned by the frame (a copy of the
            SDK's buffer).
        host_ns: Host time of arrival, ``time.monotonic_ns()``.
        device_ts: The device's own timestamp of the frame (ms for a RealSense, frame count /
            ``None`` where the SDK gives none).
        index: Number of frames the reader thread has taken since ``connect`` (0-based).
        color_order: ``"RGB"`` or ``"BGR"``.
    """

    image: np.ndarray
    host_ns: int
    device_ts: float | None
    index: int
    color_order: str

    def age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the frame arrived."""
        return ((time.monotonic_ns() if now_ns is None else now_ns) - self.host_ns) / 1e9


class FrameDevice(ABC):
    """A camera or tactile sensor behind one newest-frame reader thread (module docstring).

    Args:
        name: Human-readable name used in errors and logs.
        color_order: Channel order of the frames (``"RGB"`` or ``"BGR"``).
        shape: Expected ``(H, W, 3)`` of the frames; a frame of another shape stops the reader
            with a :class:`DeviceReadError`.
    """

    def __init__(self, name: str, color_order: str, shape: tuple[int, int, int]) -> None:
        if color_order not in ("RGB", "BGR"):
            raise ValueError(f"{name}: color_order must be 'RGB' or 'BGR', got {color_order!r}")
        if len(shape) != 3 or shape[2] != 3 or min(shape) <= 0:
            raise ValueError(f"{name}: shape must be (H, W, 3), got {shape}")
        self.name = name
        self.color_order = color_order
        self.shape = tuple(int(s) for s in shape)
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_read_index = -1

    # ------------------------------------------------------------------ subclass hooks
    @abstractmethod
    def _open(self) -> None:
        """Acquire the SDK handle (raise :class:`DeviceNotFoundError` when absent)."""

    @abstractmethod
    def _grab(self) -> tuple[np.ndarray, float | None]:
        """Block until the SDK delivers one frame; return ``(image, device_ts)``."""

    @abstractmethod
    def _close(self) -> None:
        """Release the SDK handle."""

    # ------------------------------------------------------------------ public API
    @property
    def is_connected(self) -> bool:
        return self._thread is not None

    def connect(self) -> FrameDevice:
        """Open the device and start its reader thread; returns ``self``."""
        if self._thread is not None:
            return self
        self._open()
        self._stop.clear()
        self._latest, self._error, self._last_read_index = None, None, -1
        self._thread = threading.Thread(
            target=self._reader, name=f"tactile_zoo.hw reader {self.name}", daemon=True
        )
        self._thread.start()
        logger.info("%s: connected", self.name)
        return self

    def read(self, timeout_s: float = 1.0) -> Frame:
        """The next frame newer than the last one ``read`` returned (waits up to ``timeout_s``).

        Raises:
            DeviceNotConnectedError: before ``connect`` / after ``disconnect``.
            FrameTimeoutError: no new frame within ``timeout_s``.
            DeviceReadError: the reader thread failed.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._check_alive()
                frame = self._latest
                if frame is not None and frame.index > self._last_read_index:
                    self._last_read_index = frame.index
                    return frame
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FrameTimeoutError(f"{self.name}: no new frame within {timeout_s:.3f} s")
                self._cond.wait(left)

    def read_latest(self, timeout_s: float = 1.0) -> Frame:
        """The newest frame, at once (it may be one already returned); waits up to ``timeout_s``
        only while no frame has arrived yet. Raises as :meth:`read`."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._check_alive()
                if self._latest is not None:
                    self._last_read_index = max(self._last_read_index, self._latest.index)
                    return self._latest
                left = deadline - time.monotonic()
                if left <= 0:
                    raise FrameTimeoutError(f"{self.name}: no frame within {timeout_s:.3f} s")
                self._cond.wait(left)

    def disconnect(self) -> None:
        """Stop the reader thread and release the device (a no-op when not connected)."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=5.0)
        if thread.is_alive():
            logger.warning("%s: reader thread did not stop within 5 s", self.name)
        self._thread = None
        try:
            self._close()
        finally:
            with self._cond:
                self._cond.notify_all()
            logger.info("%s: disconnected", self.name)

    def __enter__(self) -> FrameDevice:
        return self.connect()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()

    def __repr__(self) -> str:
        state = "connected" if self.is_connected else "disconnected"
        return f"{type(self).__name__}({self.name!r}, {self.color_order}, {self.shape}, {state})"

    # ------------------------------------------------------------------ internals
    def _check_alive(self) -> None:
        # Called with the condition held.
        if self._error is not None:
            raise DeviceReadError(
                f"{self.name}: the reader stopped: {type(self._error).__name__}: {self._error}"
            ) from self._error
        if self._thread is None:
            raise DeviceNotConnectedError(f"{self.name}: not connected (call connect() first)")

    def _reader(self) -> None:
        index = 0
        try:
            while not self._stop.is_set():
                image, device_ts = self._grab()
                host_ns = time.monotonic_ns()
                if self._stop.is_set():
                    break
                image = np.asarray(image)
                if image.dtype != np.uint8 or image.shape != self.shape:
                    raise DeviceError(
                        f"{self.name}: expected uint8 {self.shape} frames, got {image.dtype} "
                        f"{image.shape}"
                    )
                frame = Frame(image, host_ns, device_ts, index, self.color_order)
                with self._cond:
                    self._latest = frame  # only the newest frame is kept
                    self._cond.notify_all()
                index += 1
        except BaseException as err:  # stored for the caller; the thread just ends
            logger.error("%s: reader thread failed: %s", self.name, err)
            with self._cond:
                self._error = err
                self._cond.notify_all()
