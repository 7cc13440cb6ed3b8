"""`tactile-zoo check-data DIR` and tactile_zoo.data.check: a folder is validated before training."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from tactile_zoo.cli import main
from tactile_zoo.data import Episode, episode_path, write_episode
from tactile_zoo.data.check import check_folder

from .data.damage import damage_object_header, delete, replace_dataset, set_root_attr, truncate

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


# --------------------------------------------------------------------------- damaged folders

#: What each of the six bad files of the mixed folder carries, and what its report line says.
DAMAGES = {
    3: (lambda p: damage_object_header(p, "observations/tactile/left"), "bad object header"),
    4: (lambda p: damage_object_header(p, "observations"), "bad object header"),
    5: (lambda p: truncate(p, 0.5), "truncated"),
    6: (lambda p: set_root_attr(p, "fps", "thirty"), "'fps' must be a positive number"),
    7: (lambda p: delete(p, "action"), "missing 'action'"),
    8: (
        lambda p: replace_dataset(
            p, "observations/images/wrist", np.random.default_rng(0).random((T, 8, 10, 3))
        ),
        "expected uint8 frames",
    ),
}


def _mixed_folder(root: Path) -> Path:
    """Episodes 0-2 good, 3-8 each damaged in its own way (DAMAGES)."""
    _folder(root, *[_episode() for _ in range(9)])
    for index, (damage, _) in DAMAGES.items():
        damage(episode_path(root, index))
    return root


def test_check_data_reports_every_file_of_a_damaged_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _mixed_folder(tmp_path)
    assert main(["check-data", str(root), "--background-frames", str(BLANK)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.out + captured.err and captured.err == ""
    lines = captured.out.splitlines()
    assert len(lines) == 10, captured.out  # nine verdicts and the summary
    for index in range(9):
        line = lines[index]
        assert episode_path(root, index).name in line
        if index in DAMAGES:
            assert line.startswith("FAIL") and DAMAGES[index][1] in line, line
        else:
            assert line.startswith("ok  "), line
    assert "9 episode(s)" in lines[-1] and "3 ok, 6 with problems" in lines[-1]
    # The damaged header names the dataset it belongs to.
    assert "[/observations/tactile/left]" in lines[3]


def test_an_unforeseen_failure_of_one_file_is_reported_and_the_check_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tactile_zoo.data import check

    root = _folder(tmp_path, _episode(), _episode(), _episode())
    real = check.read_episode_info

    def fails_on_the_second(path: str | Path) -> object:
        if Path(path).name == "episode_000001.hdf5":
            raise TypeError("a reader bug")
        return real(path)

    monkeypatch.setattr(check, "read_episode_info", fails_on_the_second)
    report = check.check_folder(root, num_background_frames=BLANK)
    assert [e.ok for e in report.episodes] == [True, False, True]
    assert report.episodes[1].problems == ["cannot be checked (TypeError: a reader bug)"]


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda p: damage_object_header(p, "observations/tactile/left"), "bad object header"),
        (lambda p: set_root_attr(p, "fps", "thirty"), "'fps' must be a positive number"),
        (
            lambda p: replace_dataset(
                p,
                "observations/tactile/left",
                np.random.default_rng(0).random((24, 64, 48, 3), dtype=np.float32),
            ),
            "expected uint8 frames",
        ),
    ],
)
def test_train_on_a_damaged_folder_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: object, match: str
) -> None:
    from tests.training.conftest import tiny_pretrain_config, tiny_pretrain_episodes

    data = tmp_path / "data"
    for i, ep in enumerate(tiny_pretrain_episodes(3)):
        write_episode(episode_path(data, i), ep)
    damage(episode_path(data, 1))  # type: ignore[operator]
    config = tmp_path / "sarl.yaml"
    config.write_text(
        yaml.safe_dump(tiny_pretrain_config("sarl", tmp_path / "out", data=str(data)))
    )
    assert main(["train", str(config)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{episode_path(data, 1)}" in err and match in err, err
    assert not (tmp_path / "out" / "export").exists()
