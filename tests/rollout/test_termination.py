"""SIGTERM and SIGHUP, sent to a child process that records or runs a policy, take the Ctrl-C
path: the station is held and the unfinished episode is kept flagged."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import pytest
import yaml

import tactile_zoo

# Child processes (each imports the package): multi-process runs, still run by `make test`.
pytestmark = pytest.mark.slow

_COMMON = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import numpy as np
    from tactile_zoo.rollout import FakeStation, PolicyRunner, Recorder, fake_spec

    out = Path(sys.argv[1])

    class MarkedStation(FakeStation):
        # Writes how often it was held, for the parent to read after the signal.
        def hold(self):
            super().hold()
            (out / "holds").write_text(str(self.holds))

    # Real time (the host clock): the child runs until the parent's signal arrives.
    station = MarkedStation(fake_spec({"wrist": (4, 4, 3)}, {"left": (4, 4, 3)}, num_joints=2))

    def ready():
        if not (out / "ready").exists():
            (out / "ready").write_text("1")
    """
)

_RECORD = _COMMON + textwrap.dedent(
    """
    class Source:
        def reset(self, obs):
            self.steps = 0
        def __call__(self, obs):
            self.steps += 1
            if self.steps == 5:
                ready()
            return np.array([0.0, 0.0, 0.5])

    Recorder(station, out / "episodes").record_episode(Source(), 100000)
    """
)

_RUN = _COMMON + textwrap.dedent(
    """

    class Policy:
        cameras = tactile_sensors = ()
        tactile_color_order = "BGR"
        num_background_frames = 1
        ready = True
        def add_blank(self, obs):
            return True
        def reset(self):
            self.calls = 0
        def select_action(self, obs):
            self.calls += 1
            if self.calls == 5:
                ready()
            return np.array([0.0, 0.0, 0.5])

    PolicyRunner(Policy(), station).run(100000)
    """
)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(Path(tactile_zoo.__file__).parents[1])}


def _signal_child(
    argv: list[str], ready: Path, sig: signal.Signals, settle_s: float = 0.0
) -> subprocess.CompletedProcess[str]:
    child = subprocess.Popen(argv, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            if child.poll() is not None or time.monotonic() > deadline:
                out, err = child.communicate()
                pytest.fail(
                    f"child never got ready (rc {child.returncode}): {err.decode()[-2000:]}"
                )
            time.sleep(0.05)
        time.sleep(settle_s)
        child.send_signal(sig)
        out, err = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return subprocess.CompletedProcess(argv, child.returncode, out.decode(), err.decode())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_signalled_recording_holds_and_flags_the_unfinished_episode(
    tmp_path: Path, sig: signal.Signals
) -> None:
    script = tmp_path / "record.py"
    script.write_text(_RECORD)
    done = _signal_child([sys.executable, str(script), str(tmp_path)], tmp_path / "ready", sig)
    assert "TerminationSignal" in done.stderr, done.stderr[-2000:]
    assert (tmp_path / "holds").read_text() == "1"
    partial = tmp_path / "episodes" / "episode_000000.hdf5.partial"
    with h5py.File(partial, "r") as f:
        assert f.attrs["interrupted"]
        assert f.attrs["interrupted_by"] == f"TerminationSignal: received {sig.name}"
        assert f.attrs["num_frames"] >= 4


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_signalled_policy_run_holds_the_station(tmp_path: Path, sig: signal.Signals) -> None:
    script = tmp_path / "run.py"
    script.write_text(_RUN)
    done = _signal_child([sys.executable, str(script), str(tmp_path)], tmp_path / "ready", sig)
    assert "TerminationSignal" in done.stderr, done.stderr[-2000:]
    assert (tmp_path / "holds").read_text() == "1"


def test_a_sigterm_to_tactile_zoo_record_flags_the_episode_and_exits_as_interrupted(
    tmp_path: Path,
) -> None:
    cfg = {
        "station": {
            "fake_sensors": True,
            "fake_arm": True,
            "camera_width": 8,
            "camera_height": 6,
            "cameras": {"front": ""},
            "digits": {"left": ""},
        },
        "output_dir": str(tmp_path / "episodes"),
        "episodes": 1,
        "steps": 100000,
        "source": "hold",
        "max_age_s": 1.0,
    }
    path = tmp_path / "record.yaml"
    path.write_text(yaml.safe_dump(cfg))
    partial = tmp_path / "episodes" / "episode_000000.hdf5.partial"
    argv = [sys.executable, "-m", "tactile_zoo.cli", "record", str(path)]
    done = _signal_child(argv, partial, signal.SIGTERM, settle_s=1.0)  # a few steps written
    assert done.returncode == 130, done.stderr[-2000:]
    with h5py.File(partial, "r") as f:
        assert f.attrs["interrupted_by"] == "TerminationSignal: received SIGTERM"
