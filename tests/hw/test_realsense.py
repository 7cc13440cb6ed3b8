"""RealSenseCamera through the real SDK: a .db3 recording made with a software device."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.hw import DeviceNotFoundError, FrameTimeoutError, RealSenseCamera
from tactile_zoo.hw.fakes import write_realsense_recording

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 (tactile-zoo[hw]) not importable")


def test_playback_of_a_recording_delivers_its_frames_in_rgb_with_device_timestamps(
    tmp_path,
) -> None:
    frames = np.stack([np.full((12, 16, 3), (i, 2 * i, 3 * i), np.uint8) for i in range(6)])
    path = write_realsense_recording(tmp_path / "cam.db3", frames, fps=30)
    got = []
    with RealSenseCamera(width=16, height=12, fps=30, playback=path, timeout_s=0.3) as cam:
        while True:
            try:
                got.append(cam.read(1.0))
            except FrameTimeoutError:
                break
    # Played at the recorded 30 fps; the newest-frame reader may skip one on a loaded machine,
    # so: increasing frames, ending with the last, each with its own device timestamp.
    index = [int(f.image[0, 0, 0]) for f in got]
    assert len(got) >= 3 and index == sorted(set(index)) and index[-1] == 5
    assert [f.image[0, 0].tolist() for f in got] == [[i, 2 * i, 3 * i] for i in index]
    assert all(f.color_order == "RGB" and f.image.shape == (12, 16, 3) for f in got)
    assert [f.device_ts for f in got] == pytest.approx([1000 + i * 1000 / 30 for i in index])


def test_a_mode_the_recording_lacks_fails_fast_instead_of_blocking(tmp_path) -> None:
    path = write_realsense_recording(tmp_path / "cam.db3", np.zeros((2, 12, 16, 3), np.uint8))
    cam = RealSenseCamera(width=640, height=480, fps=30, playback=path)
    with pytest.raises(DeviceNotFoundError, match="640x480"):
        cam.connect()
    assert not cam.is_connected


def test_missing_camera_or_file_is_not_found(tmp_path) -> None:
    with pytest.raises(DeviceNotFoundError, match="not found"):
        RealSenseCamera("000000000000").connect()
    with pytest.raises(DeviceNotFoundError, match="not found"):
        RealSenseCamera(playback=tmp_path / "none.db3").connect()


def test_recording_rejects_bad_input(tmp_path) -> None:
    with pytest.raises(ValueError, match=".db3"):
        write_realsense_recording(tmp_path / "a.bag", np.zeros((1, 4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        write_realsense_recording(tmp_path / "a.db3", np.zeros((4, 4, 3), np.uint8))
