"""``tactile-zoo sim view|record|eval`` end to end on tiny settings."""

from __future__ import annotations

import json

import cv2
import pytest

from tactile_zoo.cli import main
from tactile_zoo.data import EpisodeDataset
from tactile_zoo.sim.tasks import STAGES

from .tiny import sim_policy

pytestmark = pytest.mark.usefixtures("one_thread")


def test_view_writes_a_contact_sheet(tmp_path, capsys) -> None:
    out = tmp_path / "sheet.png"
    assert main(["sim", "view", "--task", "PressHold", "--steps", "2", "--out", str(out)]) == 0
    sheet = cv2.imread(str(out))
    # Two rows of 160 px: front, wrist (4:3) and two portrait DIGIT frames (3:4).
    assert sheet.shape == (320, 2 * 213 + 2 * 120, 3)
    assert "wrote" in capsys.readouterr().out


def test_view_of_one_step_is_one_row(tmp_path, capsys) -> None:
    # Before: --steps 1 divided by zero choosing the steps shown.
    out = tmp_path / "sheet.png"
    assert main(["sim", "view", "--task", "PressHold", "--steps", "1", "--out", str(out)]) == 0
    assert cv2.imread(str(out)).shape[0] == 160


@pytest.mark.slow
def test_record_then_eval(tmp_path, capsys) -> None:
    demos = tmp_path / "demos"
    args = ["sim", "record", "--task", "PressHold", "--episodes", "2", "--out", str(demos)]
    assert main([*args, "--camera-hw", "24", "32", "--max-steps", "30"]) == 0
    assert "recorded 2 episodes" in capsys.readouterr().out
    ds = EpisodeDataset(demos, chunk_size=4)
    assert len(ds) == 2 * 30
    item = ds[(0, 0)]
    assert item["observation.images.front"].shape == (3, 24, 32)
    # The DIGIT streams are stored raw (BGR, the real sensor's shape).
    info = ds.infos[0]
    assert set(info.tactile) == {"left", "right"} and info.tactile_color_order == "BGR"

    policy = sim_policy("front")
    policy.save_pretrained(tmp_path / "policy")
    result = tmp_path / "eval.json"
    args = ["sim", "eval", "--policy", str(tmp_path / "policy"), "--task", "PressHold"]
    args += ["--episodes", "2", "--max-steps", "16", "--camera-hw", "24", "32"]
    assert main([*args, "--json", str(result)]) == 0
    out = capsys.readouterr().out
    assert "task_termination" in out and "Wilson" in out
    report = json.loads(result.read_text())
    assert report["episodes"] == 2 and report["steps"] == 16
    assert set(report["stages"]) == set(STAGES)
    # 16 steps are too few to finish: no episode reaches the last stage.
    assert report["stages"]["task_termination"]["count"] == 0
    assert len({e["seed"] for e in report["per_episode"]}) == 2
