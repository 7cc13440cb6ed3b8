"""The newest-frame reader thread, through the fakes (the same FrameDevice as the hardware)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from tactile_zoo.hw import (
    DeviceNotConnectedError,
    DeviceReadError,
    FakeDigit,
    FakeRealSense,
    FrameTimeoutError,
)
from tactile_zoo.hw.fakes import FAKE_UNPLUG_MESSAGE


def numbered_frames(n: int, shape: tuple[int, int] = (8, 6)) -> np.ndarray:
    # Frame i is filled with i, so a frame's content tells which one was delivered.
    return np.stack([np.full((*shape, 3), i, np.uint8) for i in range(n)])


def test_read_latest_is_the_newest_frame_never_a_stale_queued_one() -> None:
    with FakeDigit(numbered_frames(200), fps=200.0, loop=False) as dev:
        first = dev.read(1.0)
        time.sleep(0.2)  # ~40 frames arrive meanwhile; a queue would hand out first.index + 1
        latest = dev.read_latest()
        assert latest.index >= first.index + 10
        assert int(latest.image[0, 0, 0]) == latest.index  # the content is that frame's
        assert latest.color_order == "BGR"
        assert latest.image.shape == (8, 6, 3)
        # read() waits for a frame newer than the newest it has seen, not the next queued one.
        nxt = dev.read(1.0)
        assert nxt.index > latest.index
        assert nxt.host_ns > latest.host_ns


def test_frames_carry_host_and_device_timestamps() -> None:
    with FakeRealSense(numbered_frames(5), fps=100.0) as dev:
        before = time.monotonic_ns()
        frame = dev.read(1.0)
        assert frame.color_order == "RGB"
        assert frame.device_ts is not None
        assert abs(frame.host_ns - before) < 1e9
        assert 0 <= frame.age_s() < 1.0


def test_read_times_out_when_the_stream_stalls() -> None:
    with FakeDigit(numbered_frames(2), fps=100.0, loop=False) as dev:
        dev.read(1.0)
        dev.read(1.0)
        with pytest.raises(FrameTimeoutError, match="no new frame"):
            dev.read(0.1)
        assert dev.read_latest().index == 1  # the last frame stays readable


def test_unplug_mid_stream_raises_the_typed_error_to_every_reader() -> None:
    dev = FakeDigit(numbered_frames(3), fps=200.0, fail_after=5)
    dev.connect()
    try:
        with pytest.raises(DeviceReadError, match=FAKE_UNPLUG_MESSAGE) as info:
            for _ in range(20):
                dev.read(1.0)
        assert isinstance(info.value.__cause__, OSError)
        with pytest.raises(DeviceReadError):
            dev.read_latest()
    finally:
        dev.disconnect()


def test_reader_thread_stops_on_disconnect_and_use_after_raises() -> None:
    # A slow stream: the read after reconnecting must see the fresh stream's first frame, not
    # one the reader thread produced while the test was being scheduled.
    dev = FakeDigit(numbered_frames(1), fps=2.0)
    with pytest.raises(DeviceNotConnectedError):
        dev.read(0.1)
    dev.connect()
    dev.read(1.0)
    threads = [t for t in threading.enumerate() if t.name.endswith(dev.name)]
    assert len(threads) == 1  # one reader per device
    dev.disconnect()
    assert not threads[0].is_alive()
    with pytest.raises(DeviceNotConnectedError):
        dev.read_latest()
    dev.connect()  # reconnecting starts a fresh stream
    assert dev.read(1.0).index == 0
    dev.disconnect()


def test_fake_rejects_bad_frames() -> None:
    with pytest.raises(ValueError, match="uint8"):
        FakeDigit(np.zeros((2, 4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        FakeDigit([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)])


def test_fake_digit_streams_image_files_in_bgr(tmp_path) -> None:
    import cv2

    rgb = np.zeros((10, 8, 3), np.uint8)
    rgb[..., 0] = 200  # red
    path = tmp_path / "f.png"
    cv2.imwrite(str(path), rgb[..., ::-1])
    with FakeDigit([path], fps=100.0) as dev:
        frame = dev.read(1.0)
    assert frame.image[0, 0].tolist() == [0, 0, 200]  # BGR: red last


def test_capture_background_is_the_mean_of_new_frames() -> None:
    frames = np.stack([np.full((4, 4, 3), v, np.uint8) for v in (10, 20, 30, 40)])
    # Slow enough that read() sees every frame even on a loaded machine.
    with FakeDigit(frames, fps=20.0, loop=False) as dev:
        bg = dev.capture_background(2, warmup=2)
    assert bg.dtype == np.uint8 and bg.shape == (4, 4, 3)
    assert int(bg[0, 0, 0]) == 35
