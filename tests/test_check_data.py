"""`tactile-zoo check-data DIR` and tactile_zoo.data.check: a folder is validated before training."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from tactile_zoo.cli import main
from tactile_zoo.data import Episode, episode_path, write_episode
from tactile_zoo.data.check import check_folder

T = 30
BLANK = 10


def _episode(
    *, closed_from: int | None = BLANK, closed_to: int = T - 5, state_dim: int = 4
) -> Episode:
    rng = np.random.default_rng(0)
    gripper = np.zeros(T, dtype=bool)
    if closed_from is not None:
        gripper[closed_from:closed_to] = True
    return Episode(
        images={"wrist": rng.integers(0, 256, (T, 8, 10, 3), dtype=np.uint8)},
        tactile={
            "left": rng.integers(0, 256, (T, 12, 9, 3), dtype=np.uint8),
            "right": rng.integers(0, 256, (T, 12, 9, 3), dtype=np.uint8),
        },
        qpos=rng.normal(size=(T, state_dim)).astype(np.float32),
        gripper_closed=gripper,
        action=rng.normal(size=(T, 3)).astype(np.float32),
    )


def _folder(tmp_path: Path, *episodes: Episode) -> Path:
    for i, ep in enumerate(episodes):
        write_episode(episode_path(tmp_path, i), ep)
    return tmp_path


def test_a_good_folder_passes_with_one_line_per_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _folder(tmp_path, _episode(), _episode())
    assert main(["check-data", str(root), "--background-frames", str(BLANK)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("ok   episode_000000.hdf5: 30 frames, cameras wrist 8x10")
    assert lines[1].startswith("ok   episode_000001.hdf5")
    assert lines[-1].startswith("2 episode(s)") and "2 ok, 0 with problems" in lines[-1]


@pytest.mark.parametrize(
    "episode, problem",
    [
        (_episode(closed_from=None), "the gripper never closes"),
        (_episode(closed_from=0, closed_to=T), "the gripper never opens"),
        (_episode(closed_from=BLANK - 3), "num_background_frames=10"),
        (_episode(state_dim=5), "state_dim 5 differ from episode_000000.hdf5's 4"),
    ],
)
def test_problems_fail_the_check_naming_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], episode: Episode, problem: str
) -> None:
    root = _folder(tmp_path, _episode(), episode)
    assert main(["check-data", str(root), "--background-frames", str(BLANK)]) == 1
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "episode_000001" in x)
    assert line.startswith("FAIL") and problem in line
    assert "1 ok, 1 with problems" in out.splitlines()[-1]


def test_the_default_blank_frames_are_the_pipeline_default(tmp_path: Path) -> None:
    # 10 blank frames against num_background_frames=50: the synthetic generator's trap.
    report = check_folder(_folder(tmp_path, _episode()), num_background_frames=50)
    assert not report.ok
    assert "fewer than num_background_frames=50" in report.episodes[0].problems[0]


def test_truncated_and_corrupt_files_are_reported_by_file_and_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _folder(tmp_path, _episode(), _episode(), _episode())
    data = episode_path(root, 1).read_bytes()
    episode_path(root, 1).write_bytes(data[: len(data) // 3])
    with h5py.File(episode_path(root, 2), "r") as f:
        chunk = f["observations/tactile/right"].id.get_chunk_info(4)
    with episode_path(root, 2).open("r+b") as fh:
        fh.seek(chunk.byte_offset + 2)
        fh.write(b"\xff" * (chunk.size - 4))
    (root / "episode_000003.hdf5.partial").write_bytes(b"")
    assert main(["check-data", str(root), "--background-frames", str(BLANK)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("ok ")
    assert lines[1].startswith("FAIL episode_000001.hdf5") and "truncated" in lines[1]
    assert lines[2].startswith("FAIL episode_000002.hdf5: /observations/tactile/right:")
    assert any("unfinished recordings" in x and "episode_000003" in x for x in lines)
    # Without decoding the frames the corrupt chunk goes unnoticed; the truncation does not.
    report = check_folder(root, num_background_frames=BLANK, read_frames=False)
    assert [e.ok for e in report.episodes] == [True, False, True]


def test_an_empty_or_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-data", str(tmp_path)]) == 1
    assert "no episode files" in capsys.readouterr().out
    assert main(["check-data", str(tmp_path / "nope")]) == 2
    assert "episode folder not found" in capsys.readouterr().err
