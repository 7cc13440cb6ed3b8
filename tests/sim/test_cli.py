"""``tactile-zoo sim view|record|eval`` end to end on tiny settings."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from tactile_zoo.cli import main
from tactile_zoo.data import EpisodeDataset
from tactile_zoo.figures import HEADER_PX, MARGIN_PX
from tactile_zoo.sim.tasks import STAGES

from .tiny import sim_policy

pytestmark = pytest.mark.usefixtures("one_thread")


def test_view_writes_a_contact_sheet(tmp_path, capsys) -> None:
    out = tmp_path / "sheet.png"
    assert main(["sim", "view", "--task", "PressHold", "--steps", "2", "--out", str(out)]) == 0
    sheet = cv2.imread(str(out))
    # Two rows of 160 px: front, wrist (4:3) and two portrait DIGIT frames (3:4), under a strip
    # naming the columns and beside a margin naming the rows (the steps shown).
    assert sheet.shape == (HEADER_PX + 320, MARGIN_PX + 2 * 213 + 2 * 120, 3)
    assert (sheet[:HEADER_PX, MARGIN_PX:] < 128).any()  # column names drawn
    assert (sheet[HEADER_PX : HEADER_PX + 160, :MARGIN_PX] < 128).any()  # "step 0"
    assert (sheet[HEADER_PX + 160 :, :MARGIN_PX] < 128).any()  # the last step's name
    assert "wrote" in capsys.readouterr().out


def test_view_of_one_step_is_one_row(tmp_path, capsys) -> None:
    # Before: --steps 1 divided by zero choosing the steps shown.
    out = tmp_path / "sheet.png"
    assert main(["sim", "view", "--task", "PressHold", "--steps", "1", "--out", str(out)]) == 0
    assert cv2.imread(str(out)).shape[0] == HEADER_PX + 160


def test_task_options_reach_the_task_and_bad_ones_are_refused(tmp_path, capsys) -> None:
    out = tmp_path / "rec"
    args = ["sim", "record", "--task", "Insertion", "--episodes", "1", "--out", str(out)]
    args += ["--camera-hw", "24", "32", "--max-steps", "2"]
    assert main([*args, "--task-option", "bogus=1"]) == 2
    err = capsys.readouterr().err
    assert "Insertion has no setting 'bogus'" in err and "'jitter'" in err
    assert not out.exists()  # refused before a station was built
    # jitter=0 fixes the port: two seeds put the socket at the same place.
    from tactile_zoo.sim.catalog import make_task
    from tactile_zoo.sim.env import SimStation

    def socket(seed: int, **options: float) -> list[float]:
        station = SimStation(make_task("Insertion", **options), seed=seed, cameras=())
        station.reset()
        where = station.data.body("socket").xpos.tolist()
        station.close()
        return where

    assert socket(0, jitter=0.0) == socket(1, jitter=0.0)
    assert socket(0) != socket(1)  # the default moves it


def _frame_compression(path) -> set[object]:
    import h5py

    found: set[object] = set()
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda _, d: (
                found.add(d.compression) if isinstance(d, h5py.Dataset) and d.ndim >= 3 else None
            )
        )
    return found


def test_record_compresses_by_default_and_raw_opts_out(tmp_path, capsys) -> None:
    sizes = {}
    for name, extra in (("gzip", []), ("raw", ["--raw"])):
        out = tmp_path / name
        args = ["sim", "record", "--task", "PressHold", "--episodes", "1", "--out", str(out)]
        assert main([*args, "--camera-hw", "24", "32", "--max-steps", "8", *extra]) == 0
        assert f"MB in the folder, {name})" in capsys.readouterr().out
        (episode,) = out.glob("*.hdf5")
        assert _frame_compression(episode) == ({"gzip"} if name == "gzip" else {None})
        sizes[name] = episode.stat().st_size
    assert sizes["gzip"] < 0.9 * sizes["raw"]  # lossless on noisy DIGIT frames: about 0.78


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
    # --ledger appends the same episodes as ledger rows (condition: the policy folder).
    from tactile_zoo.rollout.ledger import read_ledgers

    assert main([*args, "--ledger", str(tmp_path / "study")]) == 0
    rows = read_ledgers([tmp_path / "study"])
    assert [(r.condition, r.task, r.trial, r.source) for r in rows] == [
        ("policy", "PressHold", 1, "sim"),
        ("policy", "PressHold", 2, "sim"),
    ]
    assert [r.extra["seed"] for r in rows] == [e["seed"] for e in report["per_episode"]]
    assert [dict(r.stages) for r in rows] == [
        {s: e[s] for s in STAGES} for e in report["per_episode"]
    ]
    # The same evaluation again (a resumed or repeated one) appends no episode twice.
    assert main([*args, "--ledger", str(tmp_path / "study")]) == 0
    assert "appended 0 trials" in capsys.readouterr().out
    assert len(read_ledgers([tmp_path / "study"])) == 2


@pytest.mark.slow
def test_a_sigterm_to_sim_record_flags_the_episode_and_exits_as_interrupted(tmp_path) -> None:
    # `docker stop` or a SLURM pre-emption sends SIGTERM: the same clean-up as Ctrl-C.
    import os
    import signal
    import subprocess
    import sys
    import time

    import h5py

    import tactile_zoo

    demos = tmp_path / "demos"
    argv = [sys.executable, "-m", "tactile_zoo.cli", "sim", "record", "--task", "PressHold"]
    argv += ["--episodes", "1", "--out", str(demos), "--camera-hw", "24", "32"]
    env = {**os.environ, "PYTHONPATH": str(Path(tactile_zoo.__file__).parents[1])}
    env["OMP_NUM_THREADS"] = "1"
    child = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    partial = demos / "episode_000000.hdf5.partial"
    try:
        # Signal once a few steps are written (two raw DIGIT frames, 0.46 MB, a step), not
        # after a fixed sleep: a whole episode can take under a second.
        deadline = time.monotonic() + 120
        while not (partial.exists() and partial.stat().st_size > 1_000_000):
            assert child.poll() is None, child.communicate()[1].decode()[-2000:]
            assert time.monotonic() < deadline, "sim record never wrote its first steps"
            time.sleep(0.01)
        child.send_signal(signal.SIGTERM)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == 130, err.decode()[-2000:]
    assert "Traceback" not in err.decode()
    with h5py.File(partial, "r") as f:
        assert f.attrs["interrupted"]
        assert f.attrs["interrupted_by"] == "TerminationSignal: received SIGTERM"
    assert not (demos / "episode_000000.hdf5").exists()


def test_record_labels_each_frame_with_the_grip_and_the_window_force(tmp_path) -> None:
    import csv

    out, labels = tmp_path / "demos", tmp_path / "labels.csv"
    args = ["sim", "record", "--task", "PressHold", "--episodes", "1", "--out", str(out)]
    assert (
        main([*args, "--camera-hw", "24", "32", "--max-steps", "110", "--labels", str(labels)]) == 0
    )
    with labels.open() as f:
        rows = list(csv.DictReader(f))
    (episode,) = out.glob("*.hdf5")
    assert len(rows) == len(EpisodeDataset(episode, cameras=())) == 110
    assert list(rows[0]) == [
        "episode",
        "frame",
        "contact_force",
        "task_force",
        "stiffness",
        "stage",
    ]
    assert {r["episode"] for r in rows} == {episode.stem}
    assert [int(r["frame"]) for r in rows] == list(range(110))
    grip = [float(r["contact_force"]) for r in rows]
    press = [float(r["task_force"]) for r in rows]
    # The hand starts open (blank background frames), then grasps the peg: the gels' force is
    # the grasp's, a step; the platen's force, what PressHold's window is on, rises only when
    # the held peg is pressed down, so the two labels differ.
    assert grip[0] == 0 and max(grip) > 20
    assert any(g > 20 and p < 0.5 for g, p in zip(grip, press, strict=True))
    assert max(press) > 5
    assert len({r["stiffness"] for r in rows}) == 1 and 500 <= float(rows[0]["stiffness"]) <= 2000
    stages = [float(r["stage"]) for r in rows]
    assert stages == sorted(stages) and set(stages) <= set(range(6))
