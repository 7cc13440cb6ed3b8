"""The recorder: fixed-rate steps into episode files, stale streams flagged, nothing finished lost."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from tactile_zoo.data import EpisodeDataset, list_episodes, read_episode
from tactile_zoo.rollout import FakeClock, FakeStation, Recorder, StationSpec

from .conftest import Scripted


def _frames(spec: StationSpec, t: int, seed: int = 1) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "images": {
            c: rng.integers(0, 256, (t, *s), dtype=np.uint8) for c, s in spec.cameras.items()
        },
        "tactile": {
            n: rng.integers(0, 256, (t, *s), dtype=np.uint8) for n, s in spec.tactile.items()
        },
    }


def test_an_episode_holds_the_observed_frames_and_applied_actions(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    frames = _frames(spec, 20)
    station = FakeStation(spec, clock=clock, **frames, observe_s=0.004)
    source = Scripted(spec)
    start = clock.now_ns()
    rec = Recorder(station, tmp_path, task="peg", sensor_serials={"left": "D1"}).record_episode(
        source, 12
    )
    assert (
        rec.complete and rec.interrupted_by is None and rec.path == tmp_path / "episode_000000.hdf5"
    )
    assert (rec.num_steps, rec.num_written, rec.flagged_steps, rec.dropped_steps) == (
        12,
        12,
        [],
        [],
    )
    # 12 steps at 30 Hz on the fake clock: the last one starts 11 periods after the first.
    assert clock.now_ns() - start == pytest.approx(11 / 30 * 1e9 + 2 * 4e6, abs=10)
    # Each stream's age is the time observe() took (stamped at the call, read on return).
    for ages in rec.ages.values():
        np.testing.assert_allclose(ages, 0.004, atol=1e-9)
    ep = read_episode(rec.path)  # type: ignore[arg-type]
    assert (len(ep), ep.fps, ep.task, ep.sensor_serials) == (12, 30.0, "peg", {"left": "D1"})
    with h5py.File(rec.path) as f:  # raw frames: deflate does not fit in a control step
        assert f["observations/images/wrist"].compression is None
    assert ep.tactile_color_order == spec.tactile_color_order
    # reset() served frame 0; the steps observe frames 1..12.
    np.testing.assert_array_equal(ep.images["wrist"], frames["images"]["wrist"][1:13])
    np.testing.assert_array_equal(ep.tactile["right"], frames["tactile"]["right"][1:13])
    np.testing.assert_allclose(ep.action, np.stack(source.actions), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.stack(station.applied), np.stack(source.actions))
    # The fake's state tracks the applied targets (joints), one step late.
    np.testing.assert_allclose(ep.qpos[1:, :2], ep.action[:-1, :2], atol=1e-6)
    assert source.resets == 1 and station.holds == 0


def test_stale_steps_are_flagged_and_dropped_or_kept(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    # Call 0 is reset(); calls 3 and 5 are steps 2 and 4, whose left tactile frame is 0.2 s old.
    lag = {"tactile.left": [0.0, 0.0, 0.0, 0.2, 0.0, 0.2]}
    rec = Recorder(FakeStation(spec, clock=clock, lag_s=lag), tmp_path).record_episode(
        Scripted(spec), 8
    )
    assert rec.complete and rec.flagged_steps == [2, 4] == rec.dropped_steps
    assert rec.path is not None
    assert rec.num_written == 6 and len(read_episode(rec.path)) == 6
    assert rec.max_age()["tactile.left"] == pytest.approx(0.2)
    kept = Recorder(
        FakeStation(spec, clock=clock, lag_s=lag), tmp_path, drop_stale=False
    ).record_episode(Scripted(spec), 8)
    assert kept.path == tmp_path / "episode_000001.hdf5"
    assert kept.flagged_steps == [2, 4] and kept.dropped_steps == [] and kept.num_written == 8
    everything = Recorder(
        FakeStation(spec, clock=clock, lag_s={"state": 1.0}), tmp_path
    ).record_episode(Scripted(spec), 3)
    assert not everything.complete and everything.path is None
    assert "no step written" in str(everything.interrupted_by)
    assert list_episodes(tmp_path) == [rec.path, kept.path]


def test_a_loop_slower_than_its_rate_reports_the_skipped_ticks(
    spec: StationSpec, clock: FakeClock, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # observe() takes 0.07 s, more than two 30 Hz periods: each step after the first overruns
    # by more than a whole period and skips one tick (the recording runs at 15 Hz): say so.
    station = FakeStation(spec, clock=clock, observe_s=0.07)
    with caplog.at_level("WARNING", logger="tactile_zoo.rollout.recorder"):
        rec = Recorder(station, tmp_path).record_episode(Scripted(spec), 6)
    assert rec.complete and rec.num_written == 6
    assert rec.skipped_ticks == 5
    assert "5 control ticks skipped over 6 steps" in caplog.text
    fast = Recorder(FakeStation(spec, clock=clock), tmp_path).record_episode(Scripted(spec), 6)
    assert fast.skipped_ticks == 0


def test_a_source_ends_an_episode_early(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    rec = Recorder(FakeStation(spec, clock=clock), tmp_path).record_episode(
        Scripted(spec, stop_after=5), 50
    )
    assert rec.complete and rec.path is not None
    assert rec.num_steps == 5 == len(read_episode(rec.path))


def test_a_device_error_keeps_finished_episodes_and_marks_the_interrupted_one(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    # Two episodes of 6 steps take calls 0..13 (reset + 6 observes each); the third episode's
    # reset is call 14, so call 17 is its step 2.
    station = FakeStation(spec, clock=clock, fail_at_step=17)
    records = Recorder(station, tmp_path).record_episodes(Scripted(spec), 5, 6)
    assert [r.complete for r in records] == [True, True, False]  # stopped after the failure
    bad = records[2]
    assert bad.path == tmp_path / "episode_000002.hdf5.partial" and bad.num_written == 2
    assert "station.observe(): FakeDeviceError" in str(bad.interrupted_by)
    assert station.holds == 1
    with h5py.File(bad.path, "r") as f:
        assert bool(f.attrs["interrupted"]) and "FakeDeviceError" in f.attrs["interrupted_by"]
        assert f["observations/qpos"].shape == (2, 3)
    assert list_episodes(tmp_path) == [records[0].path, records[1].path]
    assert len(EpisodeDataset(tmp_path)) == 12
    # The next recording does not overwrite the kept partial file.
    again = Recorder(FakeStation(spec, clock=clock), tmp_path)
    assert again.next_index() == 3
    with pytest.raises(FileExistsError, match="partial"):
        again.record_episode(Scripted(spec), 2, index=2)


def test_ctrl_c_keeps_the_partial_episode_then_propagates(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    station = FakeStation(spec, clock=clock, fail_at_step=5, fail_with=KeyboardInterrupt)
    with pytest.raises(KeyboardInterrupt):
        Recorder(station, tmp_path).record_episode(Scripted(spec), 10)
    partial = tmp_path / "episode_000000.hdf5.partial"
    with h5py.File(partial, "r") as f:
        assert (
            f.attrs["interrupted_by"].startswith("KeyboardInterrupt") and f.attrs["num_frames"] == 4
        )
    assert station.holds == 1 and list_episodes(tmp_path) == []


def test_a_bad_action_from_the_source_interrupts_without_applying_it(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    class Broken(Scripted):
        def __call__(self, obs: object) -> np.ndarray:
            a = super().__call__(obs)
            return a if self.steps < 3 else np.full_like(a, np.nan)

    station = FakeStation(spec, clock=clock)
    rec = Recorder(station, tmp_path).record_episode(Broken(spec), 10)
    assert not rec.complete and str(rec.interrupted_by).startswith("non-finite action at step 2")
    assert len(station.applied) == 2 and rec.num_written == 2 and station.holds == 1


def test_bad_settings_are_refused(spec: StationSpec, clock: FakeClock, tmp_path: Path) -> None:
    station = FakeStation(spec, clock=clock)
    with pytest.raises(ValueError, match="max_age_s must be a finite number > 0"):
        Recorder(station, tmp_path, max_age_s=0)
    with pytest.raises(ValueError, match="compression"):
        Recorder(station, tmp_path, compression="zip")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="StationSpec"):
        Recorder(object(), tmp_path)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_steps must be a positive int"):
        Recorder(station, tmp_path).record_episode(Scripted(spec), 0)


def test_a_labelling_source_executes_one_action_and_records_another(
    spec: StationSpec, clock: FakeClock, tmp_path: Path
) -> None:
    # DART-style demonstrations: the station runs the perturbed command, the file keeps the
    # source's label, clamped like a command; a label() of None stores what was executed.
    class Labelled(Scripted):
        def __call__(self, obs: object) -> np.ndarray:
            self.label_now = super().__call__(obs)
            return self.label_now + 0.002 * (self.steps % 2)

        def label(self) -> np.ndarray | None:
            return None if self.steps == 3 else self.label_now

    station = FakeStation(spec, clock=clock)
    source = Labelled(spec)
    rec = Recorder(station, tmp_path).record_episode(source, 6)
    ep = read_episode(rec.path)  # type: ignore[arg-type]
    applied, labels = np.stack(station.applied), np.stack(source.actions)
    expected = labels.copy()
    expected[2] = applied[2]  # step 3's label() was None
    np.testing.assert_allclose(ep.action, expected, rtol=0, atol=1e-6)
    assert np.abs(applied[0::2] - labels[0::2]).max() > 1e-3  # steps 0, 2, 4 ran perturbed
    # A label that is no action interrupts the episode, as a bad command does.
    source = Labelled(spec)
    source.label = lambda: np.zeros(2)  # type: ignore[method-assign]
    bad = Recorder(FakeStation(spec, clock=clock), tmp_path / "bad").record_episode(source, 6)
    assert not bad.complete and "source.label()" in str(bad.interrupted_by)
