"""The study's real station: one FR3 follower with a Franka Hand, two DIGITs on the fingers and
two RealSense cameras, as a :class:`~tactile_zoo.rollout.Station`.

State ``(8,)``: the 7 joint positions (rad) and the gripper width (m). Action ``(8,)``: 7
absolute joint targets (rad, tracked by joint impedance) and a gripper command (``>= 0.5``
closes, below opens). Observations follow :mod:`tactile_zoo.rollout.station`: camera frames
RGB, DIGIT frames BGR, each stream with the host time (ns) of its newest frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from ..rollout.safety import check_max_step
from ..rollout.station import Observation, StationSpec, timestamp_key
from ..validation import check_positive_int
from .device import DeviceError, FrameDevice
from .franka import FR3_DQ_MAX, FR3_HOME, FR3_Q_MAX, FR3_Q_MIN, GRIPPER_MAX_WIDTH, Arm

logger = logging.getLogger(__name__)

#: Names of the FR3 station's state and action entries.
FR3_STATE_NAMES = (*(f"joint{i}" for i in range(1, 8)), "gripper_width")
FR3_ACTION_NAMES = (*(f"joint{i}" for i in range(1, 8)), "gripper")
#: A gripper command at or above this closes the hand.
GRIPPER_CLOSE_THRESHOLD = 0.5


@dataclass(frozen=True)
class FR3StationConfig:
    """How to build an :class:`FR3Station` (the ``station:`` block of a record / run-policy
    config).

    Attributes:
        host: The follower's FCI address (franky-sim: its loopback address).
        realtime: Enforce real-time scheduling (PREEMPT_RT kernel).
        digits: Tactile sensor name -> DIGIT serial.
        cameras: Camera name -> RealSense serial.
        camera_width: Colour stream width (px).
        camera_height: Colour stream height (px).
        camera_fps: Colour stream rate.
        digit_resolution: ``"QVGA"`` (default) or ``"VGA"``.
        digit_fps: DIGIT rate (60 or 30 at QVGA).
        led_intensity: DIGIT LED intensity 0..15.
        home: Joint configuration (rad) ``reset`` moves to.
        control_hz: Rate the station is stepped at.
        max_joint_step: Largest joint target change per control step (rad), on every joint: at
            most the FR3's slowest joint velocity limit (2.62 rad/s) / ``control_hz``
            (0.0873 rad at 30 Hz); refused above it.
        frame_timeout_s: Longest wait for a device's first frame.
        fake_sensors: Stream grey frames from :mod:`tactile_zoo.hw.fakes` devices instead of
            the DIGITs and cameras (no serials needed).
        fake_arm: Use an in-memory :class:`~tactile_zoo.hw.fakes.FakeArm` instead of the FR3
            at ``host``. Both fakes: a dry run of a recording or rollout setup; fake sensors
            with ``host`` a franky-sim address: a rehearsal with a simulated arm.
    """

    host: str = "172.16.0.2"
    realtime: bool = False
    digits: Mapping[str, str] = field(default_factory=lambda: {"left": "", "right": ""})
    cameras: Mapping[str, str] = field(default_factory=lambda: {"front": "", "wrist": ""})
    camera_width: int = 640
    camera_height: int = 480
    camera_fps: int = 30
    digit_resolution: str = "QVGA"
    digit_fps: int = 60
    led_intensity: int = 15
    home: tuple[float, ...] = FR3_HOME
    control_hz: float = 30.0
    max_joint_step: float = 0.05
    frame_timeout_s: float = 2.0
    fake_sensors: bool = False
    fake_arm: bool = False

    def __post_init__(self) -> None:
        for name in ("camera_width", "camera_height", "camera_fps", "digit_fps"):
            check_positive_int(getattr(self, name), f"FR3StationConfig.{name}")
        if not 0 <= self.led_intensity <= 15 or self.frame_timeout_s <= 0:
            raise ValueError(
                "FR3StationConfig: led_intensity must be in 0..15 and frame_timeout_s positive, "
                f"got {self.led_intensity} and {self.frame_timeout_s}"
            )
        if len(self.home) != 7:
            raise ValueError(f"FR3StationConfig.home: expected 7 joint positions, got {self.home}")
        if not self.digits and not self.cameras:
            raise ValueError("FR3StationConfig: expected at least one DIGIT or camera")
        if not self.fake_sensors:
            unset = [n for n, s in {**self.digits, **self.cameras}.items() if not s]
            if unset:
                raise ValueError(
                    f"FR3StationConfig: no serial for {unset} (`tactile-zoo devices` lists them;"
                    " fake_sensors: true for a dry run)"
                )
        if self.max_joint_step <= 0 or self.control_hz <= 0:
            raise ValueError("FR3StationConfig: max_joint_step and control_hz must be positive")
        check_max_step(
            self.max_joint_step, FR3_DQ_MAX, self.control_hz, "FR3StationConfig.max_joint_step"
        )
        out = [
            f"joint{i + 1} = {q} (limits {lo} .. {hi})"
            for i, (q, lo, hi) in enumerate(zip(self.home, FR3_Q_MIN, FR3_Q_MAX, strict=True))
            if not lo <= q <= hi
        ]
        if out:
            raise ValueError(f"FR3StationConfig.home: outside the FR3 joint limits: {out}")


def fr3_spec(
    cameras: Mapping[str, tuple[int, int, int]],
    tactile: Mapping[str, tuple[int, int, int]],
    *,
    control_hz: float = 30.0,
    max_joint_step: float = 0.05,
    sensor_serials: Mapping[str, str] | None = None,
) -> StationSpec:
    """The :class:`StationSpec` of an FR3 station with these streams (joint limits of the FR3,
    gripper command in [0, 1]); ``sensor_serials`` (tactile name -> serial) go into
    ``extras["sensor_serials"]``, which the recorder stores in each episode.

    Raises:
        ValueError: ``max_joint_step`` above what the FR3's joint velocity limits allow at
            ``control_hz``.
    """
    check_max_step(max_joint_step, FR3_DQ_MAX, control_hz, "max_joint_step")
    return StationSpec(
        cameras=dict(cameras),
        tactile=dict(tactile),
        state_names=FR3_STATE_NAMES,
        action_names=FR3_ACTION_NAMES,
        action_low=(*FR3_Q_MIN, 0.0),
        action_high=(*FR3_Q_MAX, 1.0),
        max_step=(*(max_joint_step,) * 7, 1.0),
        control_hz=control_hz,
        tactile_color_order="BGR",
        extras={
            "gripper_max_width": GRIPPER_MAX_WIDTH,
            "sensor_serials": dict(sensor_serials or {}),
        },
    )


class FR3Station:
    """An FR3 arm + cameras + DIGITs as a :class:`~tactile_zoo.rollout.Station`.

    Args:
        arm: The follower (:class:`~tactile_zoo.hw.franka.FrankaArm`, or a fake).
        cameras: Camera name -> RGB :class:`~tactile_zoo.hw.device.FrameDevice`.
        tactile: Sensor name -> BGR frame device (:class:`~tactile_zoo.hw.digit.Digit`).
        home: Joint configuration ``reset`` moves to.
        control_hz: Control rate; goes into :attr:`spec`.
        max_joint_step: Largest joint change per control step; goes into :attr:`spec`.
        frame_timeout_s: Longest wait for a device's first frame.

    Devices are connected on construction (``close`` releases them); a device failure raises
    a :class:`~tactile_zoo.hw.device.DeviceError`.
    """

    def __init__(
        self,
        arm: Arm,
        cameras: Mapping[str, FrameDevice],
        tactile: Mapping[str, FrameDevice],
        *,
        home: tuple[float, ...] = FR3_HOME,
        control_hz: float = 30.0,
        max_joint_step: float = 0.05,
        frame_timeout_s: float = 2.0,
    ) -> None:
        for name, dev in cameras.items():
            if dev.color_order != "RGB":
                raise ValueError(f"camera {name!r}: expected an RGB device, got {dev.color_order}")
        for name, dev in tactile.items():
            if dev.color_order != "BGR":
                raise ValueError(
                    f"tactile {name!r}: expected a BGR device (DIGIT), got {dev.color_order}"
                )
        self.arm = arm
        self.cameras = dict(cameras)
        self.tactile = dict(tactile)
        self.home = np.asarray(home, np.float64)
        self.frame_timeout_s = frame_timeout_s
        self.spec = fr3_spec(
            {n: d.shape for n, d in self.cameras.items()},  # type: ignore[misc]
            {n: d.shape for n, d in self.tactile.items()},  # type: ignore[misc]
            control_hz=control_hz,
            max_joint_step=max_joint_step,
            sensor_serials={n: str(getattr(d, "serial", d.name)) for n, d in self.tactile.items()},
        )
        opened: list[Any] = []
        try:
            for dev in (*self.cameras.values(), *self.tactile.values()):
                dev.connect()
                opened.append(dev)
            arm.connect()
        except BaseException:
            for dev in opened:
                dev.disconnect()
            raise

    @classmethod
    def from_config(cls, config: FR3StationConfig) -> FR3Station:
        """Build the devices of ``config`` (the hardware, or fakes: ``fake_sensors``,
        ``fake_arm``)."""
        cameras: dict[str, FrameDevice]
        tactile: dict[str, FrameDevice]
        arm: Arm
        h, w = config.camera_height, config.camera_width
        if config.fake_sensors:
            from .digit import DIGIT_STREAMS
            from .fakes import FakeDigit, FakeRealSense

            digit_shape = DIGIT_STREAMS[config.digit_resolution][0]
            cameras = {
                n: FakeRealSense(
                    np.full((1, h, w, 3), 128, np.uint8), fps=config.camera_fps, serial=f"fake-{n}"
                )
                for n in config.cameras
            }
            tactile = {
                n: FakeDigit(
                    np.full((1, *digit_shape), 128, np.uint8),
                    fps=config.digit_fps,
                    serial=f"fake-{n}",
                )
                for n in config.digits
            }
        else:
            from .digit import Digit
            from .realsense import RealSenseCamera

            cameras = {
                n: RealSenseCamera(s, w, h, config.camera_fps, name=n)
                for n, s in config.cameras.items()
            }
            tactile = {
                n: Digit(
                    s,
                    resolution=config.digit_resolution,
                    fps=config.digit_fps,
                    led_intensity=config.led_intensity,
                    name=n,
                )
                for n, s in config.digits.items()
            }
        if config.fake_arm:
            from .fakes import FakeArm

            arm = FakeArm(config.home)
        else:
            from .franka import FrankaArm

            arm = FrankaArm(config.host, realtime=config.realtime)
        return cls(
            arm,
            cameras,
            tactile,
            home=tuple(config.home),
            control_hz=config.control_hz,
            max_joint_step=config.max_joint_step,
            frame_timeout_s=config.frame_timeout_s,
        )

    # ------------------------------------------------------------------ Station
    def observe(self) -> Observation:
        """The newest frame of every device and the arm state, each with its host time."""
        obs: dict[str, Any] = {}
        for prefix, stream, devices in (
            (CAMERA_PREFIX, "images.", self.cameras),
            (TACTILE_PREFIX, "tactile.", self.tactile),
        ):
            for name, dev in devices.items():
                frame = dev.read_latest(self.frame_timeout_s)
                obs[prefix + name] = frame.image
                obs[timestamp_key(stream + name)] = frame.host_ns
        q = self.arm.joint_positions()
        obs[timestamp_key("state")] = time.monotonic_ns()
        obs[STATE_KEY] = np.concatenate([q, [self.arm.gripper_width()]]).astype(np.float32)
        obs[GRIPPER_CLOSED_KEY] = bool(self.arm.gripper_closed())
        return obs

    def reset(self) -> Observation:
        """Open the gripper, move to :attr:`home`, and return the first observation."""
        self.arm.set_gripper(False)
        self.arm.move_to(self.home)
        return self.observe()

    def apply(self, action: np.ndarray) -> None:
        """Send one absolute ``(8,)`` action: 7 joint targets (clipped to the FR3 limits) and
        the gripper command. A non-finite action is refused (the station holds)."""
        a = np.asarray(action, np.float64)
        if a.shape != (self.spec.action_dim,):
            raise ValueError(
                f"FR3Station.apply: expected shape ({self.spec.action_dim},), got {a.shape}"
            )
        if not np.isfinite(a).all():
            self.hold()
            raise ValueError(f"FR3Station.apply: non-finite action {a.tolist()} (holding)")
        self.arm.track(np.clip(a[:7], FR3_Q_MIN, FR3_Q_MAX))
        self.arm.set_gripper(bool(a[7] >= GRIPPER_CLOSE_THRESHOLD))

    def hold(self) -> None:
        self.arm.hold()

    def close(self) -> None:
        """Hold the arm and release every device (each attempted even if one fails)."""
        errors: list[BaseException] = []
        try:
            self.arm.hold()
        except Exception as err:
            errors.append(err)
        for dev in (*self.cameras.values(), *self.tactile.values()):
            try:
                dev.disconnect()
            except Exception as err:
                errors.append(err)
        try:
            self.arm.close()
        except Exception as err:
            errors.append(err)
        if errors:
            raise DeviceError(f"FR3Station.close: {len(errors)} device(s) failed: {errors}")

    def __enter__(self) -> FR3Station:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
