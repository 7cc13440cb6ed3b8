"""A full disk or a failing write never crashes the recorder: the station is held, finished
episodes are kept, the unfinished one is flagged (when the disk allows), and the error is a
RecordingWriteError naming the file and the free space."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

import tactile_zoo
from tactile_zoo.data import list_episodes, read_episode
from tactile_zoo.data.hdf5 import EpisodeWriter
from tactile_zoo.rollout import FakeClock, FakeStation, Recorder, RecordingWriteError, StationSpec

from .conftest import Scripted


def _disk_full(*_: object, **__: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_write_error_while_appending_holds_keeps_finished_episodes_and_flags_the_rest(
    spec: StationSpec, clock: FakeClock, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    station = FakeStation(spec, clock=clock)
    recorder = Recorder(station, tmp_path)
    original = EpisodeWriter.append
    calls = {"n": 0}

    def append(self: EpisodeWriter, **kw: object) -> None:
        calls["n"] += 1
        if calls["n"] == 2 * 4 + 3:  # the third step of the third episode
            _disk_full()
        original(self, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(EpisodeWriter, "append", append)
    with pytest.raises(RecordingWriteError) as info:
        recorder.record_episodes(Scripted(spec), 5, 4)
    err = info.value
    partial = tmp_path / "episode_000002.hdf5.partial"
    assert err.path == partial and str(partial) in str(err) and "free space" in str(err)
    assert err.free_bytes is not None and f"{err.free_bytes} bytes" in str(err)
    assert isinstance(err.__cause__, OSError) and err.__cause__.errno == errno.ENOSPC
    assert station.holds == 1
    assert [p.name for p in list_episodes(tmp_path)] == [
        "episode_000000.hdf5",
        "episode_000001.hdf5",
    ]
    assert all(len(read_episode(p)) == 4 for p in list_episodes(tmp_path))
    with h5py.File(partial, "r") as f:
        assert f.attrs["interrupted"] and "RecordingWriteError" in f.attrs["interrupted_by"]
        assert f.attrs["num_frames"] == 2
    assert [r.complete for r in err.records] == [True, True, False]


def test_a_write_error_when_closing_an_episode_holds_the_station(
    spec: StationSpec, clock: FakeClock, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The audit's case: the disk filled at an episode's close, outside the error handling.
    station = FakeStation(spec, clock=clock)
    monkeypatch.setattr(EpisodeWriter, "close", _disk_full)
    with pytest.raises(RecordingWriteError, match="closing"):
        Recorder(station, tmp_path).record_episode(Scripted(spec), 3)
    assert station.holds == 1
    assert list_episodes(tmp_path) == []  # a file not closed is never an episode


def test_the_recorder_stops_before_the_disk_is_full(
    spec: StationSpec, clock: FakeClock, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    real = shutil.disk_usage
    free = {"bytes": 10**9}

    def usage(path: object) -> object:
        return real(path)._replace(free=free["bytes"])  # type: ignore[arg-type]

    monkeypatch.setattr(shutil, "disk_usage", usage)
    station = FakeStation(spec, clock=clock)
    recorder = Recorder(station, tmp_path, min_free_bytes=5000)

    class Filling(Scripted):
        def __call__(self, obs: object) -> np.ndarray:
            if self.steps == 3:
                free["bytes"] = 4000
            return super().__call__(obs)

    with pytest.raises(RecordingWriteError, match="4000 bytes free, below the recorder's reserve"):
        recorder.record_episode(Filling(spec), 10)
    assert station.holds == 1
    with h5py.File(tmp_path / "episode_000000.hdf5.partial", "r") as f:
        assert f.attrs["interrupted"] and f.attrs["num_frames"] == 3
    # Too little space to start: refused before a file is created.
    with pytest.raises(RecordingWriteError, match="reserve"):
        recorder.record_episode(Scripted(spec), 2)
    assert not (tmp_path / "episode_000001.hdf5.partial").exists()


@pytest.fixture()
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 2 MB tmpfs (root only; skipped where it cannot be mounted), unmounted afterwards."""
    mount = tmp_path / "small_disk"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


_CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from tactile_zoo.rollout import FakeClock, FakeStation, Recorder, RecordingWriteError
    from tactile_zoo.rollout import fake_spec

    spec = fake_spec({"wrist": (48, 64, 3)}, {"left": (64, 48, 3), "right": (64, 48, 3)},
                     num_joints=2)

    class Hold:
        def reset(self, obs):
            self.a = np.array([*np.asarray(obs["observation.state"], float)[:2], 0.0])
        def __call__(self, obs):
            return self.a

    station = FakeStation(spec, clock=FakeClock())
    min_free = int(sys.argv[2]) if sys.argv[2] != "default" else None
    recorder = Recorder(station, sys.argv[1], min_free_bytes=min_free)
    try:
        recorder.record_episodes(Hold(), 50, 10)
    except RecordingWriteError as err:
        print(json.dumps({"error": str(err), "holds": station.holds, "path": str(err.path),
                          "free": err.free_bytes, "complete": [r.complete for r in err.records]}))
        sys.exit(3)
    print(json.dumps({"error": None}))
    """
)


@pytest.mark.slow  # a child process
@pytest.mark.parametrize("min_free", ["default", "1"], ids=["reserve", "hdf5-meets-a-full-disk"])
def test_a_full_tmpfs_never_crashes_the_recorder(
    small_disk: Path, tmp_path: Path, min_free: str
) -> None:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    env = {**os.environ, "PYTHONPATH": str(Path(tactile_zoo.__file__).parents[1])}
    root = small_disk / "episodes"
    # A child process: a segfault (exit 139, the audit's outcome) fails the test, not pytest.
    done = subprocess.run(
        [sys.executable, str(script), str(root), min_free],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    if min_free == "1":
        # The reserve is off: HDF5 itself meets the full disk. The recorder survives it and
        # reports; HDF5 may still crash the interpreter at its exit (a failed HDF5 close leaves
        # the library unable to shut down), hence the reserve.
        assert done.returncode in (3, -signal.SIGSEGV), (done.returncode, done.stderr[-3000:])
    else:
        assert done.returncode == 3, (done.returncode, done.stdout, done.stderr[-3000:])
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["holds"] == 1 and "free space on its disk" in report["error"]
    assert report["path"] in report["error"] and report["path"].endswith(".hdf5.partial")
    finished = list_episodes(root)
    assert len(finished) >= 1 and report["complete"][: len(finished)] == [True] * len(finished)
    for path in finished:  # every finished episode intact
        assert len(read_episode(path)) == 10
    if min_free == "default" and Path(report["path"]).exists():
        # The reserve left room to flag the unfinished file.
        with h5py.File(report["path"], "r") as f:
            assert f.attrs["interrupted"]
