"""``tactile-zoo sim eval`` keeps what it did: a JSON after every episode, resumed after an
interruption, timings, chunked execution, and a video of each rollout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import tactile_zoo
from tactile_zoo.cli import main
from tactile_zoo.sim.tasks import STAGES

from .tiny import sim_policy

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("policy") / "policy"
    sim_policy("wrist").save_pretrained(path)
    return path


def _eval_args(policy: Path, result: Path, episodes: int, *extra: str) -> list[str]:
    args = ["sim", "eval", "--policy", str(policy), "--task", "PressHold", "--camera-hw", "24"]
    args += ["32", "--episodes", str(episodes), "--json", str(result), *extra]
    return args


@pytest.mark.slow
def test_eval_reports_timings_writes_videos_and_resumes(policy_dir, tmp_path, capsys) -> None:
    import av

    result, videos = tmp_path / "eval.json", tmp_path / "videos"
    steps = ["--max-steps", "6", "--n-action-steps", "3"]
    assert main(_eval_args(policy_dir, result, 2, *steps, "--video", str(videos))) == 0
    out = capsys.readouterr().out
    assert out.count("ms/step") == 2  # a progress line per episode
    report = json.loads(result.read_text())
    assert report["episodes"] == 2 and report["complete"]
    assert report["settings"]["n_action_steps"] == 3
    for entry in report["per_episode"]:
        assert entry["steps"] == 6 and entry["seconds"] > 0
        assert 0 < entry["policy_ms_per_step"] <= entry["step_ms"]
        with av.open(str(videos / entry["video"])) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        # One frame per step: wrist (4:3) and two DIGITs x (raw, subtracted) over the strip.
        assert len(frames) == 6 and frames[0].shape == (160 + 44, 213 + 4 * 120 + 1, 3)
    assert report["timing"]["policy_ms_per_step"] > 0

    # More episodes of the same settings: the two finished ones are kept, one more runs.
    assert main(_eval_args(policy_dir, result, 3, *steps)) == 0
    assert capsys.readouterr().out.count("ms/step") == 1
    resumed = json.loads(result.read_text())
    assert resumed["per_episode"][:2] == report["per_episode"]
    assert len({e["seed"] for e in resumed["per_episode"]}) == 3

    # Other settings are refused, naming the difference; the report is untouched.
    assert main(_eval_args(policy_dir, result, 3, "--max-steps", "6", "--seed", "1")) == 2
    err = capsys.readouterr().err
    assert "refusing to mix" in err and "seed: 0 there, 1 now" in err
    assert "n_action_steps: 3 there, None now" in err
    assert json.loads(result.read_text()) == resumed


@pytest.mark.slow
def test_a_killed_eval_leaves_a_valid_report_and_resumes(policy_dir, tmp_path, capsys) -> None:
    # Before: the JSON was written once, after the last episode; a killed run left nothing.
    result = tmp_path / "eval.json"
    argv = [sys.executable, "-m", "tactile_zoo.cli"]
    argv += _eval_args(policy_dir, result, 50, "--max-steps", "4")
    env = {**os.environ, "PYTHONPATH": str(Path(tactile_zoo.__file__).parents[1])}
    env["OMP_NUM_THREADS"] = "1"
    child = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 180
        while not result.exists():
            assert child.poll() is None, child.communicate()[1].decode()[-2000:]
            assert time.monotonic() < deadline, "sim eval never finished an episode"
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)  # no clean-up at all: only the atomic writes help
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    killed = json.loads(result.read_text())  # complete JSON, whatever moment the kill hit
    done = killed["episodes"]
    assert 1 <= done < 50 and not killed["complete"]
    assert len(killed["per_episode"]) == done
    assert set(STAGES) <= set(killed["per_episode"][0])

    assert main(_eval_args(policy_dir, result, done + 1, "--max-steps", "4")) == 0
    assert capsys.readouterr().out.count("ms/step") == 1
    resumed = json.loads(result.read_text())
    assert resumed["complete"] and resumed["per_episode"][:done] == killed["per_episode"]


@pytest.mark.slow
def test_the_video_background_is_the_blank_observation_of_the_episode() -> None:
    # The simulator serves one observation until the next command: the runner's blank frames
    # are that one observation, reported once, equal to the first step's frames (untouched).
    import numpy as np

    from tactile_zoo.rollout import PolicyRunner
    from tactile_zoo.rollout.capture import CapturingStation, StepBuffer
    from tactile_zoo.sim.env import SimStation

    station = SimStation("PressHold", cameras=("wrist",), camera_hw=(24, 32))
    buffer = StepBuffer(station.spec)
    capturing = CapturingStation(station, buffer.on_step, buffer.on_blank)
    PolicyRunner(sim_policy("wrist"), capturing).run(3)
    station.close()
    assert len(buffer.blanks) == 1 and len(buffer.steps) == 3
    np.testing.assert_array_equal(buffer.blanks[0]["left"], buffer.steps[0]["tactile"]["left"])


def test_eval_ensembles_with_the_given_coefficient(policy_dir, tmp_path, capsys) -> None:
    result = tmp_path / "eval.json"
    args = _eval_args(policy_dir, result, 1, "--max-steps", "3", "--ensemble", "0.1")
    assert main(args) == 0
    assert json.loads(result.read_text())["settings"]["ensemble"] == pytest.approx(0.1)
    with pytest.raises(SystemExit):  # argparse: not both
        main(_eval_args(policy_dir, tmp_path / "x.json", 1, "--ensemble", "0.1", "--no-ensemble"))
    assert "not allowed with" in capsys.readouterr().err
