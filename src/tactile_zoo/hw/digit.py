"""DIGIT tactile sensors through ``digit-interface`` (extra ``tactile-zoo[hw]``).

Frames stay in the sensor's **BGR** order (declared as ``color_order="BGR"``; the tactile
transforms reorder), portrait ``(320, 240, 3)`` at QVGA. Prefer QVGA (60 or 30 fps): VGA
streams glitch. Give each DIGIT its own USB root port (docs/hardware.md).
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

import numpy as np

from .device import (
    DeviceError,
    DeviceNotFoundError,
    FrameDevice,
    FrameTimeoutError,
    import_sdk,
)

logger = logging.getLogger(__name__)

#: Resolution name -> (frame shape as delivered, portrait (H, W, 3); allowed fps).
DIGIT_STREAMS: dict[str, tuple[tuple[int, int, int], tuple[int, ...]]] = {
    "QVGA": ((320, 240, 3), (60, 30)),
    "VGA": ((640, 480, 3), (30, 15)),
}
#: LED intensity range of a DIGIT.
DIGIT_LED_RANGE = (0, 15)


def list_digits() -> list[dict[str, str]]:
    """Connected DIGITs as ``{"serial", "dev_name", ...}`` dicts (empty when none)."""
    handler = import_sdk("digit_interface", "listing DIGIT sensors").DigitHandler
    return [dict(d) for d in handler.list_digits()]


class _Reads(Protocol):
    name: str

    def read(self, timeout_s: float = ...) -> Any: ...


def mean_of_frames(
    device: _Reads, n: int, *, warmup: int = 0, timeout_s: float = 2.0
) -> np.ndarray:
    """Mean of ``n`` new frames of ``device`` after skipping ``warmup`` frames; uint8 (H, W, 3).

    The background a tactile encoder subtracts: capture it while nothing touches the gel.
    """
    if n < 1 or warmup < 0:
        raise ValueError(f"{device.name}: expected n >= 1 and warmup >= 0, got {n}, {warmup}")
    for _ in range(warmup):
        device.read(timeout_s)
    total: np.ndarray | None = None
    for _ in range(n):
        image = device.read(timeout_s).image.astype(np.float64)
        total = image if total is None else total + image
    assert total is not None
    return np.clip(np.rint(total / n), 0, 255).astype(np.uint8)


class Digit(FrameDevice):
    """One DIGIT by serial.

    Args:
        serial: The sensor's serial (``tactile-zoo devices`` lists them), e.g. ``"D20001"``.
        resolution: ``"QVGA"`` (320x240, default) or ``"VGA"`` (640x480, glitches).
        fps: 60 or 30 at QVGA, 30 or 15 at VGA.
        led_intensity: 0..15.
        name: Name in logs and errors (default the serial).

    Frames: uint8 ``(320, 240, 3)`` BGR at QVGA (``(640, 480, 3)`` at VGA); ``device_ts`` is
    ``None`` (the UVC stream carries no timestamp the SDK exposes).
    """

    def __init__(
        self,
        serial: str,
        *,
        resolution: str = "QVGA",
        fps: int = 60,
        led_intensity: int = 15,
        name: str | None = None,
    ) -> None:
        if resolution not in DIGIT_STREAMS:
            raise ValueError(
                f"Digit: resolution must be one of {list(DIGIT_STREAMS)}, got {resolution!r}"
            )
        shape, rates = DIGIT_STREAMS[resolution]
        if fps not in rates:
            raise ValueError(f"Digit: {resolution} streams at {rates} fps, got {fps}")
        lo, hi = DIGIT_LED_RANGE
        if not lo <= led_intensity <= hi:
            raise ValueError(f"Digit: led_intensity must be in {lo}..{hi}, got {led_intensity}")
        super().__init__(name or serial, "BGR", shape)
        self.serial = serial
        self.resolution = resolution
        self.fps = fps
        self.led_intensity = led_intensity
        self._dev: Any = None

    def _open(self) -> None:
        sdk = import_sdk("digit_interface", "Digit")
        found = [d["serial"] for d in sdk.DigitHandler.list_digits()]
        if self.serial not in found:
            raise DeviceNotFoundError(
                f"DIGIT {self.serial!r} not found; connected: {found or 'none'} (check the USB "
                "cable and the udev rule, docs/hardware.md)"
            )
        dev = sdk.Digit(self.serial)
        try:
            dev.connect()  # sets QVGA 60 fps, LED 15: then ours
            dev.set_resolution(sdk.Digit.STREAMS[self.resolution])
            dev.set_fps(self.fps)
            dev.set_intensity(self.led_intensity)
        except Exception as err:  # the SDK raises bare Exception
            raise DeviceError(f"DIGIT {self.serial}: cannot open the stream: {err}") from err
        self._dev = dev

    def _grab(self) -> tuple[np.ndarray, float | None]:
        frame = self._dev.get_frame()
        if frame.shape == (self.shape[1], self.shape[0], 3):  # landscape from the driver
            frame = np.ascontiguousarray(frame.transpose(1, 0, 2))
        return frame, None

    def _close(self) -> None:
        if self._dev is not None:
            try:
                self._dev.disconnect()
            except Exception as err:  # releasing an unplugged device fails; nothing to do
                logger.warning("DIGIT %s: release failed: %s", self.serial, err)
            self._dev = None

    def capture_background(
        self, n: int = 50, *, warmup: int = 30, timeout_s: float = 2.0
    ) -> np.ndarray:
        """Mean of ``n`` frames after ``warmup`` frames (the LED and exposure settle), uint8
        ``(H, W, 3)`` BGR. Call with nothing touching the gel."""
        t0 = time.monotonic()
        try:
            background = mean_of_frames(self, n, warmup=warmup, timeout_s=timeout_s)
        except FrameTimeoutError as err:
            raise FrameTimeoutError(f"DIGIT {self.serial}: background capture: {err}") from err
        logger.info(
            "DIGIT %s: background of %d frames in %.2f s", self.serial, n, time.monotonic() - t0
        )
        return background
