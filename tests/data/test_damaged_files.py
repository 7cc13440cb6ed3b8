"""Damaged episode files (issue 21, findings 5 and 6): every reader failure is an
``EpisodeFileError`` naming the file and the dataset or attribute, and frames that are not uint8
are refused when a dataset is built, never served wrongly scaled."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tactile_zoo.data import (
    Episode,
    EpisodeDataset,
    episode_path,
    read_episode,
    read_episode_info,
    write_episode,
)
from tactile_zoo.data.check import check_episode
from tactile_zoo.data.episode_reader import EpisodeFileError
from tactile_zoo.protocols import InputSpec
from tactile_zoo.transforms import for_encoder

from .damage import (
    as_group,
    damage_object_header,
    delete,
    flip_byte,
    object_addresses,
    replace_dataset,
    set_root_attr,
    truncate,
)

T = 12
CAMERA = "observations/images/wrist"
SENSOR = "observations/tactile/left"

READERS: dict[str, Callable[[Path], object]] = {
    "read_episode_info": read_episode_info,
    "read_episode": read_episode,
    "EpisodeDataset": lambda p: EpisodeDataset(p),
    "EpisodeDataset+tactile": lambda p: EpisodeDataset(p, tactile_transform=_raw_pipeline()),
}


def _raw_pipeline() -> Any:
    spec = InputSpec(channels=3, size=(6, 4), mean=(0.5,) * 3, std=(0.25,) * 3)
    return functools.partial(for_encoder, spec, num_background_frames=2)


def _episode(seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        images={"wrist": rng.integers(0, 256, (T, 8, 10, 3), dtype=np.uint8)},
        tactile={"left": rng.integers(0, 256, (T, 12, 9, 3), dtype=np.uint8)},
        qpos=rng.normal(size=(T, 4)).astype(np.float32),
        gripper_closed=np.arange(T) >= 4,
        action=rng.normal(size=(T, 3)).astype(np.float32),
    )


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return write_episode(episode_path(tmp_path, 0), _episode())


def _refused(path: Path, read: Callable[[Path], object]) -> EpisodeFileError:
    with pytest.raises(EpisodeFileError) as err:
        read(path)
    assert err.value.path == path and str(path) in str(err.value)
    return err.value


# --------------------------------------------------------------------------- object headers


@pytest.mark.parametrize(
    "key",
    [
        CAMERA,
        SENSOR,
        "observations/qpos",
        "observations/gripper_closed",
        "action",
        "observations/images",
        "observations",
    ],
)
@pytest.mark.parametrize("reader", list(READERS))
def test_a_damaged_object_header_names_the_file_and_the_dataset(
    good: Path, key: str, reader: str
) -> None:
    damage_object_header(good, key)
    err = _refused(good, READERS[reader])
    assert "bad object header" in err.reason and "truncated or corrupt" in err.reason
    # The object at fault, or (a damaged group) the first thing opened inside it.
    assert err.dataset is not None and err.dataset.startswith(key), err
    assert f"[/{err.dataset}]" in str(err)


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(which=st.integers(0, 10**6), at=st.integers(0, 47), mask=st.integers(1, 255))
def test_any_bit_flip_in_an_object_header_is_read_or_named(
    tmp_path: Path, which: int, at: int, mask: int
) -> None:
    # Not every flipped bit is detectable (HDF5 v1 headers carry no checksum), but none may
    # escape as h5py's KeyError/ValueError or an AttributeError, and check-data must report it.
    path = write_episode(tmp_path / "ep.hdf5", _episode(), overwrite=True)
    addresses = object_addresses(path)
    key = sorted(addresses)[which % len(addresses)]
    flip_byte(path, addresses[key] + at, mask)
    for read in READERS.values():
        try:
            read(path)
        except EpisodeFileError as err:
            assert err.path == path
    report = check_episode(path, num_background_frames=2)
    assert report.ok or report.problems


# --------------------------------------------------------------------------- truncation


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.1, 0.35, 0.6, 0.9, 0.999])
def test_a_truncated_file_at_any_length_is_named(good: Path, fraction: float) -> None:
    truncate(good, fraction)
    for read in READERS.values():
        _refused(good, read)
    assert not check_episode(good, num_background_frames=2).ok


# --------------------------------------------------------------------------- attributes


@pytest.mark.parametrize(
    "name, value, match",
    [
        ("fps", "thirty", r"'fps' must be a positive number .*got str 'thirty'"),
        ("fps", "30", r"'fps' must be a positive number .*got str '30'"),
        ("fps", -30.0, r"'fps' must be a positive number"),
        ("fps", np.nan, r"'fps' must be a positive number"),
        ("fps", np.array([30.0, 30.0]), r"'fps' must be a positive number .*got ndarray"),
        ("format_version", "one", r"unsupported episode format_version 'one'"),
        ("task", 5, r"'task' must be a string, got int 5"),
        ("tactile_color_order", "XYZ", r"'tactile_color_order' must be 'RGB' or 'BGR'"),
        ("cameras", "wrist", r"'cameras' is not JSON"),
        ("cameras", '{"wrist": 1}', r"'cameras' must be a JSON list of names"),
        ("tactile_sensors", "[1, 2]", r"'tactile_sensors' must be a JSON list of names"),
        ("sensor_serials", '["D20001"]', r"'sensor_serials' must be a JSON object of strings"),
        ("sensor_serials", '{"left": 7}', r"'sensor_serials' must be a JSON object of strings"),
        ("interrupted", "no", r"'interrupted' must be a boolean"),
    ],
)
def test_a_root_attribute_of_the_wrong_type_is_named(
    good: Path, name: str, value: Any, match: str
) -> None:
    set_root_attr(good, name, value)
    for read in READERS.values():
        err = _refused(good, read)
        assert err.dataset is None
        assert pytest.raises(EpisodeFileError, read, good).match(match)


# --------------------------------------------------------------------------- layout


@pytest.mark.parametrize(
    "damage, dataset, match",
    [
        (lambda p: delete(p, "action"), "action", "missing 'action'"),
        (lambda p: delete(p, "observations/tactile"), "observations/tactile", "missing"),
        (lambda p: as_group(p, "action"), "action", "expected a dataset, got Group"),
        (lambda p: as_group(p, SENSOR), SENSOR, "expected a dataset, got Group"),
        (
            lambda p: replace_dataset(p, "observations/qpos", np.full((T, 4), "x", dtype="S1")),
            "observations/qpos",
            "expected float32 values, got |S1",
        ),
        (
            lambda p: replace_dataset(p, "action", np.zeros((T, 3), dtype=np.complex64)),
            "action",
            "expected float32 values, got complex64",
        ),
    ],
)
def test_missing_or_mistyped_datasets_are_named(
    good: Path, damage: Callable[[Path], None], dataset: str, match: str
) -> None:
    damage(good)
    for read in READERS.values():
        err = _refused(good, read)
        assert err.dataset == dataset and match in err.reason, err


# --------------------------------------------------------------------------- frame dtypes


def _frames(dtype: str) -> np.ndarray:
    rng = np.random.default_rng(1)
    if dtype == "float32":  # already scaled to [0, 1]: what a foreign converter writes
        return rng.random((T, 8, 10, 3), dtype=np.float32)
    return rng.integers(0, 4096, (T, 8, 10, 3)).astype(dtype)


@pytest.mark.parametrize("dtype", ["float32", "uint16", "float64", "int64"])
def test_camera_frames_that_are_not_uint8_are_refused_naming_the_file(
    good: Path, dtype: str
) -> None:
    replace_dataset(good, CAMERA, _frames(dtype))
    for read in READERS.values():
        err = _refused(good, read)
        assert err.dataset == CAMERA and "expected uint8 frames" in err.reason
        assert f"got {dtype}" in err.reason


@pytest.mark.parametrize("dtype", ["float32", "uint16"])
def test_tactile_frames_that_are_not_uint8_are_refused_naming_the_file(
    good: Path, dtype: str
) -> None:
    replace_dataset(good, SENSOR, _frames(dtype)[:, :, :9].repeat(2, axis=1)[:, :12])
    err = _refused(good, READERS["EpisodeDataset+tactile"])
    assert err.dataset == SENSOR and "expected uint8 frames (values 0..255" in err.reason


def test_a_folder_is_refused_at_the_file_with_float_frames(tmp_path: Path) -> None:
    for i in range(3):
        write_episode(episode_path(tmp_path, i), _episode(seed=i))
    replace_dataset(episode_path(tmp_path, 2), CAMERA, _frames("float32"))
    with pytest.raises(EpisodeFileError, match=r"episode_000002\.hdf5 \[/observations/images"):
        EpisodeDataset(tmp_path)


def test_in_memory_frames_swapped_for_floats_are_refused() -> None:
    episode = _episode()
    episode.images["wrist"] = episode.images["wrist"] / 255.0
    with pytest.raises(TypeError, match=r"in-memory episode 0: images\['wrist'\].*uint8"):
        EpisodeDataset([episode])


def test_a_pipeline_error_is_not_reported_as_a_damaged_file(
    good: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Only h5py's errors mean a damaged file; a bug in the tactile pipeline keeps its own type.
    ds = EpisodeDataset(good, tactile_transform=_raw_pipeline())

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("pipeline bug")

    monkeypatch.setattr(ds.pipeline, "process_at", broken)
    with pytest.raises(ValueError, match="pipeline bug") as err:
        ds[5]
    assert not isinstance(err.value, EpisodeFileError)
