"""Fixed-rate pacing on an injectable clock, and stream matching by host timestamp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tactile_zoo.rollout import (
    FakeClock,
    FakeStation,
    RateLimiter,
    StationSpec,
    nearest_frame,
    nearest_index,
    stream_ages,
    synchronize,
    timestamp_key,
)


def test_rate_limiter_keeps_a_fixed_grid_and_skips_after_an_overrun() -> None:
    clock = FakeClock(1000)
    rate = RateLimiter(10.0, clock)
    assert rate.wait() == 1000
    clock.advance(0.03)  # a short step: wait sleeps to the next tick
    assert rate.wait() == 1000 + 100_000_000 and clock.now_ns() == 1000 + 100_000_000
    clock.advance(0.25)  # overran by 1.5 periods: one tick is skipped, no burst
    tick = rate.wait()
    assert tick == 1000 + 300_000_000 and rate.skipped == 1
    assert rate.wait() == 1000 + 400_000_000  # back on the grid
    with pytest.raises(ValueError, match="hz must be a finite number > 0"):
        RateLimiter(0.0, clock)


@given(
    st.lists(st.integers(0, 10**12), min_size=1, max_size=20),
    st.integers(-(10**6), 10**12 + 10**6),
)
def test_nearest_frame_is_the_one_closest_in_time(ts: list[int], t: int) -> None:
    frames = [f"frame{i}" for i in range(len(ts))]
    i = nearest_index(ts, t)
    assert nearest_frame(frames, ts, t) == frames[i]
    assert abs(ts[i] - t) == min(abs(x - t) for x in ts)
    assert all(abs(x - t) > abs(ts[i] - t) for x in ts[:i])  # earliest on a tie


def test_nearest_frame_rejects_mismatched_input() -> None:
    with pytest.raises(ValueError, match="2 frames but 3 timestamps"):
        nearest_frame([0, 1], [0, 1, 2], 0)
    with pytest.raises(ValueError, match="non-empty"):
        nearest_index([], 0)


def test_synchronize_picks_the_buffered_frame_nearest_the_step(
    spec: StationSpec, clock: FakeClock
) -> None:
    obs = dict(FakeStation(spec, clock=clock).observe())
    buffer = np.stack([np.full((6, 8, 3), v, np.uint8) for v in (10, 20, 30)])
    now = clock.now_ns()
    obs["observation.images.wrist"] = buffer
    obs[timestamp_key("images.wrist")] = np.array([now - 90, now - 40, now + 50])
    out = synchronize(obs, spec, now)
    assert out["observation.images.wrist"].shape == (6, 8, 3)
    assert int(out["observation.images.wrist"][0, 0, 0]) == 20  # the frame 40 ns old
    assert out[timestamp_key("images.wrist")] == now - 40
    assert obs["observation.images.wrist"] is buffer  # the input is left alone
    obs[timestamp_key("images.wrist")] = np.array([now, now])
    with pytest.raises(ValueError, match="3 frames needs as many timestamps"):
        synchronize(obs, spec, now)


def test_stream_ages_are_seconds_since_each_stamp(spec: StationSpec, clock: FakeClock) -> None:
    station = FakeStation(spec, clock=clock, lag_s={"tactile.left": 0.05, "state": [0.0, 0.2]})
    obs = station.observe()
    ages = stream_ages(obs, spec, clock.now_ns())
    assert set(ages) == set(spec.streams())
    assert ages["tactile.left"] == pytest.approx(0.05) and ages["images.wrist"] == 0.0
    assert stream_ages(station.observe(), spec, clock.now_ns())["state"] == pytest.approx(0.2)
    grid = FakeStation(spec, clock=FakeClock(10**9 + 10_000_000), stream_hz={"tactile.left": 50.0})
    # 1.01 s on a 50 Hz grid: the last frame was taken at 1.0 s (tick 50), 10 ms before.
    assert grid.observe()[timestamp_key("tactile.left")] == 10**9
    del obs[timestamp_key("state")]
    with pytest.raises(KeyError, match="timestamp.state"):
        stream_ages(obs, spec, 0)
