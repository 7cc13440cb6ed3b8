"""Stand-ins for the hardware, for tests, demos and dry runs of a recording setup.

* :class:`FakeDigit` / :class:`FakeRealSense`: :class:`~tactile_zoo.hw.device.FrameDevice`\\ s
  streaming arrays or image files at a set rate, through the same newest-frame reader thread as
  the real devices; ``fail_after=k`` raises an ``OSError`` (what an unplugged USB camera gives)
  in the reader after ``k`` frames, so callers see a
  :class:`~tactile_zoo.hw.device.DeviceReadError`.
* :func:`write_realsense_recording`: a ``.db3`` recording made with pyrealsense2's software
  device, which :class:`~tactile_zoo.hw.realsense.RealSenseCamera` plays back
  (``RealSenseCamera(playback=path)``): the real SDK path without a camera.
* :class:`FakeArm`: an in-memory arm with the :class:`~tactile_zoo.hw.franka.Arm` interface whose
  joints follow their target with a first-order lag (franky-sim is the faithful stand-in; this
  one costs nothing).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..rollout.process import LIBFRANKA_ROBOT_PORT, server_process
from .device import FrameDevice, import_sdk
from .franka import FR3_HOME, FR3_Q_MAX, FR3_Q_MIN, GRIPPER_MAX_WIDTH

#: What a fake raises in its reader after ``fail_after`` frames (an unplugged UVC device).
FAKE_UNPLUG_MESSAGE = "fake device unplugged"


def _load_frames(
    frames: np.ndarray | Sequence[np.ndarray] | Sequence[str | Path], color_order: str
) -> list[np.ndarray]:
    if isinstance(frames, np.ndarray):
        if frames.ndim == 3:
            frames = frames[None]
        items: list[np.ndarray] = list(frames)
    else:
        items = []
        for item in frames:
            if isinstance(item, str | Path):
                import cv2

                image = cv2.imread(str(item), cv2.IMREAD_COLOR)  # BGR
                if image is None:
                    raise FileNotFoundError(f"fake device: cannot read image {item}")
                items.append(image if color_order == "BGR" else image[..., ::-1])
            else:
                items.append(np.asarray(item))
    if not items:
        raise ValueError("fake device: expected at least one frame, got none")
    shape = items[0].shape
    for i, image in enumerate(items):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(
                f"fake device: frame {i} must be uint8 (H, W, 3), got {image.dtype} {image.shape}"
            )
        if image.shape != shape:
            raise ValueError(f"fake device: frame {i} has shape {image.shape}, frame 0 {shape}")
    return [np.ascontiguousarray(x) for x in items]


class _FakeStream(FrameDevice):
    """Frames from memory at ``fps``, looping (or stopping after the last when ``loop=False``)."""

    def __init__(
        self,
        frames: np.ndarray | Sequence[np.ndarray] | Sequence[str | Path],
        *,
        fps: float,
        name: str,
        color_order: str,
        loop: bool = True,
        fail_after: int | None = None,
    ) -> None:
        if fps <= 0:
            raise ValueError(f"{name}: fps must be positive, got {fps}")
        if fail_after is not None and fail_after < 0:
            raise ValueError(f"{name}: fail_after must be >= 0 or None, got {fail_after}")
        self.frames = _load_frames(frames, color_order)
        super().__init__(name, color_order, self.frames[0].shape)
        self.fps = float(fps)
        self.loop = loop
        self.fail_after = fail_after
        self._count = 0
        self._next_t = 0.0

    def _open(self) -> None:
        self._count = 0
        self._next_t = time.monotonic()

    def _grab(self) -> tuple[np.ndarray, float | None]:
        if self.fail_after is not None and self._count >= self.fail_after:
            raise OSError(f"{self.name}: {FAKE_UNPLUG_MESSAGE} after {self._count} frames")
        if not self.loop and self._count >= len(self.frames):
            self._stop.wait()  # the stream ended: no new frames, the reader idles until stopped
            return self.frames[-1], None
        # Paced like a sensor: one frame per period, late frames not caught up in a burst.
        self._next_t = max(self._next_t + 1.0 / self.fps, time.monotonic())
        self._stop.wait(max(0.0, self._next_t - time.monotonic()))
        image = self.frames[self._count % len(self.frames)]
        self._count += 1
        return image.copy(), float(self._count - 1)

    def _close(self) -> None:
        pass


class FakeDigit(_FakeStream):
    """A DIGIT stand-in: BGR frames (default ``(320, 240, 3)`` as a DIGIT gives) at ``fps``.

    Args:
        frames: ``(N, H, W, 3)`` / ``(H, W, 3)`` uint8 in BGR order, a sequence of such arrays,
            or image file paths (read with OpenCV, hence BGR). ``None``: a mid-grey frame.
        fps: Frame rate (a DIGIT: 60 at QVGA).
        serial: Reported as the device name.
        loop: Start again after the last frame (else the stream stalls there).
        fail_after: Raise in the reader after this many frames (an unplug).
    """

    def __init__(
        self,
        frames: np.ndarray | Sequence[np.ndarray] | Sequence[str | Path] | None = None,
        *,
        fps: float = 60.0,
        serial: str = "FAKE-DIGIT",
        loop: bool = True,
        fail_after: int | None = None,
    ) -> None:
        if frames is None:
            frames = np.full((1, 320, 240, 3), 128, np.uint8)
        super().__init__(
            frames, fps=fps, name=serial, color_order="BGR", loop=loop, fail_after=fail_after
        )

    def capture_background(
        self, n: int = 50, *, warmup: int = 0, timeout_s: float = 2.0
    ) -> np.ndarray:
        """Mean of ``n`` new frames after ``warmup`` frames, uint8 ``(H, W, 3)`` (as
        :meth:`tactile_zoo.hw.digit.Digit.capture_background`)."""
        from .digit import mean_of_frames

        return mean_of_frames(self, n, warmup=warmup, timeout_s=timeout_s)


class FakeRealSense(_FakeStream):
    """A RealSense stand-in: RGB frames at ``fps`` (default a grey ``(48, 64, 3)`` frame).

    Args as :class:`FakeDigit`, frames in RGB order (image files are converted).
    """

    def __init__(
        self,
        frames: np.ndarray | Sequence[np.ndarray] | Sequence[str | Path] | None = None,
        *,
        fps: float = 30.0,
        serial: str = "FAKE-REALSENSE",
        loop: bool = True,
        fail_after: int | None = None,
    ) -> None:
        if frames is None:
            frames = np.full((1, 48, 64, 3), 128, np.uint8)
        super().__init__(
            frames, fps=fps, name=serial, color_order="RGB", loop=loop, fail_after=fail_after
        )


def write_realsense_recording(path: str | Path, frames: np.ndarray, *, fps: int = 30) -> Path:
    """Record ``frames`` (uint8 ``(N, H, W, 3)`` RGB) as a RealSense colour stream in a ``.db3``
    file, through pyrealsense2's software device and recorder, paced at ``fps`` (it takes
    ``N / fps`` seconds); device timestamps are ``1000 + i * 1000 / fps`` ms. Returns the
    path."""
    rs = import_sdk("pyrealsense2", "write_realsense_recording")
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"write_realsense_recording: path must end in .db3, got {path.name}")
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3 or not len(frames):
        raise ValueError(
            f"write_realsense_recording: expected uint8 (N, H, W, 3) frames with N >= 1, got "
            f"{frames.dtype} {frames.shape}"
        )
    _, h, w, _ = frames.shape
    device = rs.software_device()
    sensor = device.add_sensor("Color")
    stream = rs.video_stream()
    stream.type, stream.index, stream.uid = rs.stream.color, 0, 0
    stream.width, stream.height, stream.fps, stream.bpp = w, h, fps, 3
    stream.fmt = rs.format.rgb8
    intrinsics = rs.intrinsics()
    intrinsics.width, intrinsics.height = w, h
    intrinsics.fx = intrinsics.fy = float(w)
    intrinsics.ppx, intrinsics.ppy = w / 2, h / 2
    intrinsics.model, intrinsics.coeffs = rs.distortion.none, [0.0] * 5
    stream.intrinsics = intrinsics
    profile = sensor.add_video_stream(stream)
    recorder = rs.recorder(str(path), device)
    queue = rs.frame_queue(len(frames) + 1)
    sensor.open(profile)
    sensor.start(queue)
    t0 = time.monotonic()
    try:
        for i, image in enumerate(frames):
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(image)
            frame.bpp, frame.stride = 3, w * 3
            frame.timestamp = 1000.0 + i * 1000.0 / fps
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = i
            frame.profile = profile.as_video_stream_profile()
            # The recorder stamps frames with the host clock: pace them so that a real-time
            # playback streams at fps.
            time.sleep(max(0.0, t0 + i / fps - time.monotonic()))
            sensor.on_video_frame(frame)
            queue.wait_for_frame(1000)  # the recorder has written it once the queue has it
    finally:
        sensor.stop()
        sensor.close()
        del recorder  # closing the recorder finishes the file
    return path


class FakeArm:
    """An in-memory FR3 with the :class:`~tactile_zoo.hw.franka.Arm` interface.

    Each joint follows its target with a first-order lag of time constant ``tau_s`` (computed on
    read, no thread); torque commands are recorded, not simulated. ``fail_after`` makes the
    ``n``-th state read raise (a lost connection).
    """

    def __init__(
        self,
        q0: Sequence[float] = FR3_HOME,
        *,
        tau_s: float = 0.05,
        fail_after: int | None = None,
        name: str = "fake-fr3",
    ) -> None:
        self.name = name
        self._q = np.asarray(q0, np.float64).copy()
        self._target = self._q.copy()
        self._t = time.monotonic()
        self.tau_s = tau_s
        self.fail_after = fail_after
        self._reads = 0
        self._lock = threading.Lock()
        self.connected = False
        self.last_torque = np.zeros(7)
        self.closed_command = False
        self.holds = 0
        self.targets: list[np.ndarray] = []

    def connect(self) -> FakeArm:
        self.connected = True
        return self

    def _advance(self) -> None:
        from .device import DeviceNotConnectedError, DeviceReadError

        if not self.connected:
            raise DeviceNotConnectedError(f"{self.name}: not connected (call connect() first)")
        self._reads += 1
        if self.fail_after is not None and self._reads > self.fail_after:
            raise DeviceReadError(f"{self.name}: connection lost (fake, after {self.fail_after})")
        now = time.monotonic()
        alpha = 1.0 - np.exp(-(now - self._t) / self.tau_s)
        self._q = self._q + alpha * (self._target - self._q)
        self._t = now

    def joint_positions(self) -> np.ndarray:
        with self._lock:
            self._advance()
            return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        with self._lock:
            return (self._target - self._q) / self.tau_s

    def external_torques(self) -> np.ndarray:
        return np.zeros(7)

    def gripper_width(self) -> float:
        return 0.0 if self.closed_command else GRIPPER_MAX_WIDTH

    def gripper_closed(self) -> bool:
        return self.closed_command

    def set_gripper(self, closed: bool) -> None:
        self.closed_command = bool(closed)

    def track(self, q: np.ndarray) -> None:
        q = np.asarray(q, np.float64)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise ValueError(f"{self.name}: track expects 7 finite joint positions, got {q}")
        with self._lock:
            self._target = np.clip(q, FR3_Q_MIN, FR3_Q_MAX)
            self.targets.append(self._target.copy())

    def move_to(self, q: np.ndarray, *, speed_factor: float = 0.1) -> None:
        with self._lock:
            self._q = np.clip(np.asarray(q, np.float64), FR3_Q_MIN, FR3_Q_MAX)
            self._target = self._q.copy()

    def command_torque(self, tau: np.ndarray) -> None:
        self.last_torque = np.asarray(tau, np.float64).copy()

    def hold(self) -> None:
        with self._lock:
            self._target = self._q.copy()
            self.holds += 1

    def close(self) -> None:
        self.connected = False


@contextlib.contextmanager
def franky_sim_server(host: str = "127.0.0.2", *, timeout_s: float = 60.0) -> Iterator[str]:
    """Run franky-sim (MuJoCo, one FR3 + hand) in a subprocess bound to ``host``; yields the
    host once the robot port accepts connections, stops the process on exit.

    Two robots (a teleoperation leader and follower) need two servers on two loopback addresses,
    e.g. ``127.0.0.2`` and ``127.0.0.3``. ``tactile_zoo.sim.server.SimServer`` serves the
    simulator's scene (table, task objects, gels) the same way.
    """
    import_sdk("franky_sim", "franky_sim_server")
    cmd = [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco", "--hostname", host]
    with server_process(cmd, host, LIBFRANKA_ROBOT_PORT, name="franky-sim", timeout_s=timeout_s):
        yield host
