"""Adapters for the study's hardware: DIGIT sensors, RealSense cameras, Franka FR3 arms, the
bilateral teleoperation and the FR3 station, plus fakes for tests and dry runs.

Every SDK (digit-interface, pyrealsense2, franky-control) is imported only when a device is
opened; a missing one raises an ImportError naming the extra ``tactile-zoo[hw]``.
"""

from .device import (
    DeviceError,
    DeviceNotConnectedError,
    DeviceNotFoundError,
    DeviceReadError,
    Frame,
    FrameDevice,
    FrameTimeoutError,
)
from .digit import Digit, list_digits
from .fakes import FakeArm, FakeDigit, FakeRealSense, franky_sim_server, write_realsense_recording
from .franka import Arm, FrankaArm
from .realsense import RealSenseCamera, list_realsense
from .station import FR3Station, FR3StationConfig, fr3_spec
from .teleop import BilateralCommand, BilateralTeleop, TeleopConfig, bilateral_law

__all__ = [
    "Arm",
    "BilateralCommand",
    "BilateralTeleop",
    "DeviceError",
    "DeviceNotConnectedError",
    "DeviceNotFoundError",
    "DeviceReadError",
    "Digit",
    "FR3Station",
    "FR3StationConfig",
    "FakeArm",
    "FakeDigit",
    "FakeRealSense",
    "Frame",
    "FrameDevice",
    "FrameTimeoutError",
    "FrankaArm",
    "RealSenseCamera",
    "TeleopConfig",
    "bilateral_law",
    "fr3_spec",
    "franky_sim_server",
    "list_digits",
    "list_realsense",
    "write_realsense_recording",
]
