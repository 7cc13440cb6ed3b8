"""LeRobot v3 datasets -> episode files, on tiny v3 datasets this test writes with pyarrow + av.

The datasets follow LeRobot 0.4's v3.0 layout (``meta/info.json``, ``meta/episodes``,
``meta/tasks.parquet``, one data parquet and one mp4 per stream holding both episodes back to
back). Videos are encoded losslessly (``libx264rgb``, ``crf=0``), so frames compare exactly.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tactile_zoo.cli import main
from tactile_zoo.data import list_episodes, read_episode
from tactile_zoo.data.lerobot import GripperThreshold, import_lerobot

FPS = 30
CAMERA, TACTILE = "observation.images.wrist", "observation.images.digit"
SHAPES = {CAMERA: (24, 32, 3), TACTILE: (32, 24, 3)}
LENGTHS = (5, 7)
TASKS = ("wipe the board", "insert the plug")
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def _episodes(seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for n in LENGTHS:
        state = rng.normal(size=(n, 8)).astype(np.float32)
        out.append(
            {
                CAMERA: rng.integers(0, 256, (n, *SHAPES[CAMERA]), dtype=np.uint8),
                TACTILE: rng.integers(0, 256, (n, *SHAPES[TACTILE]), dtype=np.uint8),
                "observation.state": state,
                "action": rng.normal(size=(n, 8)).astype(np.float32),
                "gripper": state[:, 7] > 0,
                "gripper_position": rng.random(n).astype(np.float32),
            }
        )
    return out


def _write_video(path: Path, frames: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264rgb", rate=FPS, options={"crf": "0"})
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = "rgb24"
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def _png(frame: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", frame[..., ::-1])
    assert ok
    return data.tobytes()


def write_v3(
    root: Path,
    episodes: list[dict[str, np.ndarray]],
    *,
    image_keys: tuple[str, ...] = (),
    version: str = "v3.0",
    video_offset_s: float = 0.0,
) -> Path:
    """A LeRobot v3.0 dataset: ``image_keys`` as PNG columns in the parquet, the other image
    streams as one mp4 each; ``video_offset_s`` shifts the recorded episode start times."""
    features: dict[str, Any] = {}
    for key, shape in SHAPES.items():
        dtype = "image" if key in image_keys else "video"
        features[key] = {
            "dtype": dtype,
            "shape": list(shape),
            "names": ["height", "width", "channels"],
        }
    for key in ("observation.state", "action"):
        features[key] = {"dtype": "float32", "shape": [8], "names": None}
    features["gripper"] = {"dtype": "bool", "shape": [1], "names": None}
    features["gripper_position"] = {"dtype": "float32", "shape": [1], "names": None}
    for key in ("frame_index", "episode_index", "index", "task_index"):
        features[key] = {"dtype": "int64", "shape": [1], "names": None}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    info = {
        "codebase_version": version,
        "fps": FPS,
        "total_episodes": len(episodes),
        "total_frames": sum(LENGTHS),
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    rows: dict[str, list[Any]] = {k: [] for k in features}
    meta: dict[str, list[Any]] = {"episode_index": [], "tasks": [], "length": []}
    start = 0
    for e, ep in enumerate(episodes):
        n = len(ep["action"])
        rows["observation.state"] += ep["observation.state"].tolist()
        rows["action"] += ep["action"].tolist()
        rows["gripper"] += ep["gripper"].tolist()
        rows["gripper_position"] += ep["gripper_position"].tolist()
        rows["frame_index"] += list(range(n))
        rows["episode_index"] += [e] * n
        rows["index"] += list(range(start, start + n))
        rows["task_index"] += [e] * n
        rows["timestamp"] += [t / FPS for t in range(n)]
        for key in image_keys:
            rows[key] += [
                {"bytes": _png(f), "path": f"frame_{i}.png"} for i, f in enumerate(ep[key])
            ]
        meta["episode_index"].append(e)
        meta["tasks"].append([TASKS[e]])
        meta["length"].append(n)
        for key, value in (("data/chunk_index", 0), ("data/file_index", 0)):
            meta.setdefault(key, []).append(value)
        for key in SHAPES:
            if key not in image_keys:
                for name, value in (
                    ("chunk_index", 0),
                    ("file_index", 0),
                    ("from_timestamp", start / FPS + video_offset_s),
                    ("to_timestamp", (start + n) / FPS + video_offset_s),
                ):
                    meta.setdefault(f"videos/{key}/{name}", []).append(value)
        start += n
    columns = {
        k: (pa.array(v, pa.list_(pa.float32(), 8)) if k in ("observation.state", "action") else v)
        for k, v in rows.items()
        if v
    }
    data = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data.parent.mkdir(parents=True)
    # Rows of the two episodes interleaved: the reader must select and order by index itself.
    table = pa.table(columns)
    pq.write_table(table.take(np.argsort(np.array(rows["frame_index"]), kind="stable")), data)
    episodes_file = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    episodes_file.parent.mkdir(parents=True)
    pq.write_table(pa.table(meta), episodes_file)
    # As pandas writes it: the task string is the index column.
    pq.write_table(
        pa.table({"task_index": [0, 1], "__index_level_0__": list(TASKS)}).replace_schema_metadata(
            {"pandas": json.dumps({"index_columns": ["__index_level_0__"]})}
        ),
        root / "meta" / "tasks.parquet",
    )
    for key in SHAPES:
        if key not in image_keys:
            frames = np.concatenate([ep[key] for ep in episodes])
            _write_video(
                root / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0), frames
            )
    return root


@pytest.fixture(scope="module")
def episodes() -> list[dict[str, np.ndarray]]:
    return _episodes()


@pytest.fixture(scope="module")
def dataset(
    tmp_path_factory: pytest.TempPathFactory, episodes: list[dict[str, np.ndarray]]
) -> Path:
    return write_v3(tmp_path_factory.mktemp("lerobot") / "ds", episodes)


def test_import_maps_every_stream(
    dataset: Path, episodes: list[dict[str, np.ndarray]], tmp_path: Path
) -> None:
    written = import_lerobot(
        dataset, tmp_path, tactile_keys=[f"{TACTILE}=left"], gripper_key="gripper"
    )
    assert written == list_episodes(tmp_path) and len(written) == 2
    for path, expected, task in zip(written, episodes, TASKS, strict=True):
        ep = read_episode(path)
        assert list(ep.images) == ["wrist"] and list(ep.tactile) == ["left"]
        np.testing.assert_array_equal(ep.images["wrist"], expected[CAMERA])  # lossless video
        np.testing.assert_array_equal(ep.tactile["left"], expected[TACTILE])
        np.testing.assert_array_equal(ep.qpos, expected["observation.state"])
        np.testing.assert_array_equal(ep.action, expected["action"])
        np.testing.assert_array_equal(ep.gripper_closed, expected["gripper"])
        assert (ep.task, ep.fps, ep.tactile_color_order) == (task, FPS, "RGB")


def test_gripper_threshold_and_overrides(
    dataset: Path, episodes: list[dict[str, np.ndarray]], tmp_path: Path
) -> None:
    above = import_lerobot(
        dataset,
        tmp_path / "above",
        tactile_keys={TACTILE: "left"},
        gripper_threshold="7:0.25",
        task="usb_c",
        episodes=[1],
        camera_keys=[f"{CAMERA}=front"],
    )
    below = import_lerobot(
        dataset,
        tmp_path / "below",
        tactile_keys={TACTILE: "left"},
        gripper_threshold=GripperThreshold(7, 0.25, below=True),
        episodes=[1],
    )
    assert [p.name for p in above] == ["episode_000001.hdf5"]
    state = episodes[1]["observation.state"]
    ep = read_episode(above[0])
    np.testing.assert_array_equal(ep.gripper_closed, state[:, 7] > 0.25)
    assert ep.task == "usb_c" and list(ep.images) == ["front"]
    np.testing.assert_array_equal(read_episode(below[0]).gripper_closed, state[:, 7] < 0.25)


def test_stream_selection_errors(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="both camera and tactile"):
        import_lerobot(dataset, tmp_path, tactile_keys=[CAMERA], camera_keys=[CAMERA])
    with pytest.raises(ValueError, match="same name"):
        import_lerobot(dataset, tmp_path, camera_keys=[f"{CAMERA}=x", f"{TACTILE}=x"])
    with pytest.raises(ValueError, match=r"no episodes \[5\]"):
        import_lerobot(dataset, tmp_path, episodes=[5])


def test_hub_dataset_is_downloaded_with_only_the_streams_asked_for(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import huggingface_hub

    calls: list[dict[str, Any]] = []

    def fake_snapshot(repo_id: str, **kwargs: Any) -> str:
        calls.append({"repo_id": repo_id, **kwargs})
        return str(dataset)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", fake_snapshot)
    written = import_lerobot(
        "someone/usb_c", tmp_path, camera_keys=[CAMERA], revision="v3.0", episodes=[0]
    )
    assert len(written) == 1
    [call] = calls
    assert (call["repo_id"], call["repo_type"], call["revision"]) == (
        "someone/usb_c",
        "dataset",
        "v3.0",
    )
    assert f"videos/{CAMERA}/**/*" in call["allow_patterns"]
    assert not any(TACTILE in p for p in call["allow_patterns"])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("7:0.5", GripperThreshold(7, 0.5)),
        ("0:>-1e-2", GripperThreshold(0, -0.01)),
        (" 3 : < 2 ", GripperThreshold(3, 2.0, below=True)),
    ],
)
def test_gripper_threshold_text(text: str, expected: GripperThreshold) -> None:
    assert GripperThreshold.parse(text) == expected


def test_image_columns_are_read_too(episodes: list[dict[str, np.ndarray]], tmp_path: Path) -> None:
    root = write_v3(tmp_path / "ds", episodes, image_keys=(TACTILE,))
    [path] = import_lerobot(root, tmp_path / "out", tactile_keys=[TACTILE], episodes=[0])
    np.testing.assert_array_equal(read_episode(path).tactile["digit"], episodes[0][TACTILE])


def test_missing_streams_are_refused_naming_what_there_is(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="observation.images.gelsight") as err:
        import_lerobot(dataset, tmp_path, tactile_keys=["observation.images.gelsight"])
    message = str(err.value)
    assert CAMERA in message and TACTILE in message and "observation.state" in message
    with pytest.raises(ValueError, match="'grip'"):
        import_lerobot(dataset, tmp_path, gripper_key="grip")
    with pytest.raises(ValueError, match="observation.joints"):
        import_lerobot(dataset, tmp_path, state_key="observation.joints")
    with pytest.raises(ValueError, match="outside the 8-D state"):
        import_lerobot(dataset, tmp_path, gripper_threshold="8:0.5")
    assert list_episodes(tmp_path) == []


def test_a_gripper_position_column_is_no_closed_signal(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="values other than 0/1"):
        import_lerobot(dataset, tmp_path, gripper_key="gripper_position")
    with pytest.raises(ValueError, match="not both"):
        import_lerobot(dataset, tmp_path, gripper_key="gripper", gripper_threshold="7:0")


def test_misaligned_video_is_refused(episodes: list[dict[str, np.ndarray]], tmp_path: Path) -> None:
    root = write_v3(tmp_path / "ds", episodes, video_offset_s=0.5 / FPS)
    with pytest.raises(ValueError, match="timestamps disagree"):
        import_lerobot(root, tmp_path / "out")
    assert list_episodes(tmp_path / "out") == []  # the partial file was discarded


def test_other_versions_and_existing_files_are_refused(
    episodes: list[dict[str, np.ndarray]], dataset: Path, tmp_path: Path
) -> None:
    old = write_v3(tmp_path / "old", episodes, version="v2.1")
    with pytest.raises(ValueError, match="convert_dataset_v21_to_v30"):
        import_lerobot(old, tmp_path / "out")
    import_lerobot(dataset, tmp_path / "out", episodes=[0])
    with pytest.raises(FileExistsError):
        import_lerobot(dataset, tmp_path / "out", episodes=[0])
    import_lerobot(dataset, tmp_path / "out", episodes=[0], overwrite=True)


def test_missing_extra_names_it(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ImportError, match=r"tactile-zoo\[lerobot\]"):
        import_lerobot(dataset, tmp_path)


def test_cli_imports_and_reports_errors(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["import-lerobot", str(dataset), "--out", str(tmp_path / "out")]
    assert main([*args, "--tactile-keys", f"{TACTILE}=left", "--gripper-threshold", "7:0"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    assert [list(read_episode(p).tactile) for p in list_episodes(tmp_path / "out")] == [
        ["left"]
    ] * 2
    assert main([*args, "--tactile-keys", "observation.images.gelsight"]) == 2
    assert "observation.images.gelsight" in capsys.readouterr().err
    assert main(args) == 2  # the episodes exist now
    assert "--overwrite" in capsys.readouterr().err
