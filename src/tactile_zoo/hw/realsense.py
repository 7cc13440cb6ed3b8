"""Intel RealSense colour cameras through ``pyrealsense2`` (extra ``tactile-zoo[hw]``; the
import needs the Debian package ``libusb-1.0-0``).

Colour frames come as RGB (``rs.format.rgb8``), copied out of the SDK's buffer, with the
device timestamp (ms) kept in :attr:`Frame.device_ts`. The configuration is checked with
``config.can_resolve`` before ``pipeline.start``: with the camera absent, ``start`` would block
for 15 s before failing. ``playback=path`` streams a ``.db3`` recording (for example one written
by :func:`tactile_zoo.hw.fakes.write_realsense_recording`) through the same code.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from .device import DeviceError, DeviceNotFoundError, FrameDevice, import_sdk

logger = logging.getLogger(__name__)


def list_realsense() -> list[dict[str, str]]:
    """Connected RealSense devices as ``{"serial", "name", "usb"}`` dicts (empty when none)."""
    rs = import_sdk("pyrealsense2", "listing RealSense cameras")
    out = []
    for dev in rs.context().query_devices():

        def info(key: Any, dev: Any = dev) -> str:
            return str(dev.get_info(key)) if dev.supports(key) else ""

        out.append(
            {
                "serial": info(rs.camera_info.serial_number),
                "name": info(rs.camera_info.name),
                "usb": info(rs.camera_info.usb_type_descriptor),
            }
        )
    return out


class RealSenseCamera(FrameDevice):
    """One RealSense colour stream by serial, or a recording.

    Args:
        serial: The camera's serial (``tactile-zoo devices`` lists them); ignored with
            ``playback``.
        width: Colour stream width (a D405 gives colour from its stereo module: use a mode
            it lists, e.g. 640x480 @ 30).
        height: Colour stream height.
        fps: Colour stream rate.
        playback: A ``.db3`` recording to stream instead of a camera (at the recorded pace,
            once: after its last frame ``read`` times out).
        name: Name in logs and errors (default the serial or the file name).
        timeout_s: A live camera that delivers no frame for this long stops the reader with a
            :class:`~tactile_zoo.hw.device.DeviceReadError` (unplugged).

    Frames: uint8 ``(height, width, 3)`` RGB; ``device_ts`` in ms (the camera's clock).
    """

    def __init__(
        self,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        *,
        playback: str | Path | None = None,
        name: str | None = None,
        timeout_s: float = 5.0,
    ) -> None:
        if serial is None and playback is None:
            raise ValueError("RealSenseCamera: give a serial or a playback file")
        if min(width, height, fps) <= 0:
            raise ValueError(
                f"RealSenseCamera: width, height, fps must be positive, got "
                f"{width}, {height}, {fps}"
            )
        label = name or (str(serial) if playback is None else Path(playback).name)
        super().__init__(label, "RGB", (height, width, 3))
        self.serial = serial
        self.width, self.height, self.fps = width, height, fps
        self.playback = Path(playback) if playback is not None else None
        self.timeout_s = timeout_s
        self._pipeline: Any = None

    def _open(self) -> None:
        rs = import_sdk("pyrealsense2", "RealSenseCamera")
        pipeline, config = rs.pipeline(), rs.config()
        if self.playback is not None:
            if not self.playback.is_file():
                raise DeviceNotFoundError(f"RealSense recording not found: {self.playback}")
            config.enable_device_from_file(str(self.playback), repeat_playback=False)
        else:
            serials = [d["serial"] for d in list_realsense()]
            if self.serial not in serials:
                raise DeviceNotFoundError(
                    f"RealSense {self.serial!r} not found; connected: {serials or 'none'}"
                )
            config.enable_device(str(self.serial))
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        # Fail fast: an unresolvable configuration makes start() block 15 s, then raise.
        if not config.can_resolve(rs.pipeline_wrapper(pipeline)):
            raise DeviceNotFoundError(
                f"{self.name}: no colour stream {self.width}x{self.height} rgb8 @ {self.fps} fps "
                "on this device (or it is busy)"
            )
        try:
            pipeline.start(config)
        except RuntimeError as err:
            raise DeviceError(f"{self.name}: cannot start the stream: {err}") from err
        self._pipeline = pipeline

    def _grab(self) -> tuple[np.ndarray, float | None]:
        while True:
            try:
                frames = self._pipeline.wait_for_frames(int(self.timeout_s * 1000))
            except RuntimeError as err:
                if self.playback is not None:
                    # The recording ended: no new frames; the reader idles until stopped.
                    self._stop.wait()
                    return np.zeros(self.shape, np.uint8), None
                raise DeviceError(f"{self.name}: {err}") from err
            color = frames.get_color_frame()
            if color:
                image = np.asanyarray(color.get_data()).copy()  # the SDK reuses its buffer
                return image, float(color.get_timestamp())

    def _close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            except RuntimeError as err:
                logger.warning("%s: stop failed: %s", self.name, err)
            self._pipeline = None
