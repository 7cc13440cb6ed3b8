from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from tactile_zoo.data import (
    EpisodeDataset,
    GripperGatedSampler,
    make_synthetic_episodes,
    read_episode,
    synthetic_episode,
    write_episode,
)
from tactile_zoo.data.hdf5 import episode_path
from tactile_zoo.data.synthetic import grasp_script
from tactile_zoo.protocols import InputSpec
from tactile_zoo.transforms import for_encoder

# Small stand-ins for the encoders' specs: a background-subtracted single-frame ResNet-like
# input, a Sparsh-like stacked pair (stride 4), and a raw T3-like input without background.
SINGLE = InputSpec(channels=3, size=(32, 24), mean=(0.5,) * 3, std=(0.25,) * 3)
STACKED = InputSpec(channels=6, size=(40, 30), frame_stride=4, needs_background=True)
RAW = InputSpec(channels=3, size=(28, 28), needs_background=False)

LENGTHS = (30, 34)
NUM_BG = 8


def _tt(spec: InputSpec, num_background_frames: int = NUM_BG) -> functools.partial:
    """The dataset's tactile transform: a factory ``colour order -> pipeline``."""
    return functools.partial(for_encoder, spec, num_background_frames=num_background_frames)


@pytest.fixture(scope="module")
def episodes_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("episodes")
    for i, length in enumerate(LENGTHS):
        write_episode(
            episode_path(root, i),
            synthetic_episode(
                length=length,
                seed=i,
                camera_hw=(24, 32),
                tactile_hw=(64, 48),
                num_blank_frames=NUM_BG,
            ),
        )
    return root


def test_window_keys_shapes_and_dtypes(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, tactile_transform=_tt(SINGLE), chunk_size=5)
    assert len(ds) == sum(LENGTHS) and ds.num_episodes == 2
    item = ds[3]
    assert set(item) == {
        "observation.images.wrist",
        "observation.images.side",
        "observation.tactile.left",
        "observation.tactile.right",
        "observation.state",
        "observation.gripper_closed",
        "action",
        "action_is_pad",
        "episode_index",
        "frame_index",
    }
    assert item["observation.images.wrist"].shape == (3, 24, 32)
    assert item["observation.images.wrist"].dtype == torch.float32
    assert 0.0 <= float(item["observation.images.side"].min()) <= 1.0
    assert item["observation.tactile.left"].shape == (3, 32, 24)
    assert item["observation.state"].shape == (8,)
    assert (
        item["observation.gripper_closed"].shape == () and item["action_is_pad"].dtype == torch.bool
    )
    assert item["action"].shape == (5, 8)
    ep = read_episode(ds.paths[0])
    np.testing.assert_array_equal(
        item["observation.images.wrist"].permute(1, 2, 0).mul(255).round().byte().numpy(),
        ep.images["wrist"][3],
    )
    np.testing.assert_array_equal(item["observation.state"].numpy(), ep.qpos[3])
    np.testing.assert_array_equal(item["action"].numpy(), ep.action[3:8])


def test_flat_and_pair_indexing_agree_and_cross_episode_boundary(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=3)
    assert ds.locate(LENGTHS[0]) == (1, 0)
    a, b = ds[LENGTHS[0] + 2], ds[(1, 2)]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert int(a["episode_index"]) == 1 and int(a["frame_index"]) == 2
    with pytest.raises(IndexError):
        ds[(1, LENGTHS[1])]
    with pytest.raises(IndexError):
        ds[len(ds)]


@given(chunk=st.integers(1, 12), back=st.integers(1, 12))
def test_padding_at_episode_end(episodes_dir: Path, chunk: int, back: int) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=chunk)
    length = LENGTHS[1]
    t = length - back
    item = ds[(1, t)]
    valid = min(chunk, back)
    expected_pad = np.arange(chunk) >= valid
    np.testing.assert_array_equal(item["action_is_pad"].numpy(), expected_pad)
    actions = read_episode(ds.paths[1]).action
    np.testing.assert_array_equal(item["action"][:valid].numpy(), actions[t : t + valid])
    # Padded steps repeat the last action, as LeRobot's clamped indices do.
    np.testing.assert_array_equal(
        item["action"][valid:].numpy(), np.repeat(actions[-1:], chunk - valid, axis=0)
    )


_DATASETS: dict[tuple[str, int], EpisodeDataset] = {}


@given(batch=st.integers(1, 5), chunk=st.sampled_from([1, 4, 9]), start=st.integers(0, 60))
def test_collated_batches_have_the_policy_shapes(
    episodes_dir: Path, batch: int, chunk: int, start: int
) -> None:
    key = (str(episodes_dir), chunk)
    if key not in _DATASETS:
        _DATASETS[key] = EpisodeDataset(
            episodes_dir, tactile_transform=_tt(STACKED), chunk_size=chunk
        )
    ds = _DATASETS[key]
    items = [ds[(start + i) % len(ds)] for i in range(batch)]
    b = torch.utils.data.default_collate(items)
    assert b["observation.images.wrist"].shape == (batch, 3, 24, 32)
    assert b["observation.tactile.right"].shape == (batch, 6, 40, 30)
    assert b["observation.state"].shape == (batch, 8)
    assert b["observation.gripper_closed"].shape == (batch,)
    assert b["action"].shape == (batch, chunk, 8) and b["action_is_pad"].shape == (batch, chunk)


def test_vision_only_dataset_has_no_tactile_keys(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=2, cameras=["side"])
    item = ds[0]
    assert ds.pipeline is None and ds.tactile_sensors == ()
    assert not any(k.startswith("observation.tactile.") for k in item)
    assert "observation.images.wrist" not in item


def test_tactile_pipeline_uses_background_of_first_frames(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, tactile_transform=_tt(SINGLE), chunk_size=2)
    ep = read_episode(ds.paths[1])
    frames = ep.tactile["right"]
    pipe = for_encoder(SINGLE, color_order="BGR", num_background_frames=NUM_BG)
    background = frames[:NUM_BG].astype(np.float64).mean(0)
    np.testing.assert_allclose(ds.background(1, "right"), background, atol=1e-4)
    for t in (0, 5, 20):
        expected = pipe(frames[t], background=background.astype(np.float32))[0]
        torch.testing.assert_close(ds[(1, t)]["observation.tactile.right"], expected)
    # A blank frame minus its own background is mid-grey (0.5) before normalisation, i.e. 0.
    assert float(ds[(1, 0)]["observation.tactile.right"].abs().amax()) < 0.1
    # Contact changes the input; the background is estimated once and cached.
    closed = np.nonzero(ep.gripper_closed)[0]
    closed_t = int(closed[len(closed) // 2])
    assert float(ds[(1, closed_t)]["observation.tactile.right"].abs().amax()) > 0.3
    assert ds.background(1, "right") is ds.background(1, "right")


def test_stacked_encoder_frames_t_and_t_minus_stride_clipped_at_start(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, tactile_transform=_tt(STACKED), chunk_size=2)
    frames = read_episode(ds.paths[0]).tactile["left"]
    pipe = for_encoder(STACKED, color_order="BGR", num_background_frames=NUM_BG)
    bg = pipe.estimate_background(frames)
    sequence = pipe.process_sequence(frames, background=bg)
    single = dataclasses.replace(STACKED, channels=3, frame_stride=None)
    per_frame = for_encoder(single, color_order="BGR")(frames, background=bg)
    for t in (0, 2, 3, 4, 17):
        x = ds[(0, t)]["observation.tactile.left"]
        assert x.shape == (6, 40, 30)
        torch.testing.assert_close(x, sequence[t])
        torch.testing.assert_close(x[:3], per_frame[t])
        torch.testing.assert_close(x[3:], per_frame[max(t - 4, 0)])


def test_encoder_without_background_sees_raw_frames(episodes_dir: Path) -> None:
    ds = EpisodeDataset(
        episodes_dir, tactile_transform=_tt(RAW, 50), chunk_size=2, tactile_sensors=["left"]
    )
    frames = read_episode(ds.paths[0]).tactile["left"]
    assert ds.background(0, "left") is None
    torch.testing.assert_close(
        ds[(0, 9)]["observation.tactile.left"], for_encoder(RAW)(frames[9])[0]
    )
    assert "observation.tactile.right" not in ds[0]


def test_stats_are_per_dimension_mean_and_std(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=4)
    stats = ds.stats()
    eps = [read_episode(p) for p in ds.paths]
    qpos = np.concatenate([e.qpos for e in eps]).astype(np.float64)
    action = np.concatenate([e.action for e in eps]).astype(np.float64)
    assert set(stats) == {"observation.state", "action"}
    for key, data in (("observation.state", qpos), ("action", action)):
        assert set(stats[key]) == {"mean", "std"}
        assert stats[key]["mean"].dtype == torch.float32 and stats[key]["mean"].shape == (8,)
        np.testing.assert_allclose(stats[key]["mean"].numpy(), data.mean(0), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(stats[key]["std"].numpy(), data.std(0), rtol=1e-5, atol=1e-6)


def test_dataloader_workers_open_their_own_files(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, tactile_transform=_tt(SINGLE), chunk_size=3)
    ds[0]  # the parent opens a handle first: workers must not reuse it
    loader = DataLoader(ds, batch_size=8, num_workers=2, shuffle=False)
    batches = list(loader)
    assert sum(len(b["action"]) for b in batches) == len(ds)
    first = batches[0]
    assert first["observation.tactile.left"].shape == (8, 3, 32, 24)
    assert first["observation.gripper_closed"].shape == (8,)
    torch.testing.assert_close(
        first["observation.tactile.left"][5], ds[5]["observation.tactile.left"]
    )


def test_gripper_gated_sampler_pairs_index_the_dataset(episodes_dir: Path) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=1)
    sampler = GripperGatedSampler(ds.gripper_masks(), 20, closed_fraction=1.0, seed=0)
    items = [ds[pair] for step in range(3) for pair in sampler.indices(step)]
    assert all(bool(i["observation.gripper_closed"]) for i in items)


def test_make_synthetic_episodes_writes_learnable_grasps(tmp_path: Path) -> None:
    paths = make_synthetic_episodes(tmp_path, 2, length=40, camera_hw=(24, 32), tactile_hw=(64, 48))
    assert [p.name for p in paths] == ["episode_000000.hdf5", "episode_000001.hdf5"]
    ep = read_episode(paths[1])
    closed = ep.gripper_closed
    assert closed.any() and not closed[:10].any() and not closed[-1]
    # Contact shows in touch: frames during the grasp differ from the blank ones far more
    # than sensor noise does.
    blank = ep.tactile["left"][:10].astype(np.float32)
    noise = np.abs(blank[1:] - blank[:1]).mean()
    mid = int(np.nonzero(closed)[0][len(np.nonzero(closed)[0]) // 2])
    contact = np.abs(ep.tactile["left"][mid].astype(np.float32) - blank.mean(0)).max()
    assert noise < 2.0 and contact > 20.0
    # ... and in the state (the opening shrinks) and the action (gripper command).
    assert ep.qpos[mid, -1] < ep.qpos[0, -1] - 0.3
    script = grasp_script(length=40, seed=1, camera_hw=(24, 32), tactile_hw=(64, 48))
    np.testing.assert_array_equal(ep.action[:, -1], script.command.astype(np.float32))
    # The measured gripper state lags the command (the fingers take a few steps to close).
    np.testing.assert_array_equal(closed, script.closure > 0.5)
    first_command = int(np.nonzero(script.command)[0][0])
    assert int(np.nonzero(closed)[0][0]) > first_command
    np.testing.assert_allclose(ep.action[:-1, :7], ep.qpos[1:, :7], atol=1e-6)
    # Same seed, same data; another seed, other data.
    again = make_synthetic_episodes(
        tmp_path / "b", 1, length=40, camera_hw=(24, 32), tactile_hw=(64, 48)
    )
    np.testing.assert_array_equal(
        read_episode(again[0]).tactile["right"], read_episode(paths[0]).tactile["right"]
    )
    assert not np.array_equal(read_episode(paths[0]).qpos, ep.qpos)


def test_bad_arguments_raise_clear_errors(episodes_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="chunk_size"):
        EpisodeDataset(episodes_dir, chunk_size=0)
    with pytest.raises(ValueError, match="lacks streams"):
        EpisodeDataset(episodes_dir, chunk_size=2, cameras=["top"])
    with pytest.raises(ValueError, match="lacks streams"):
        EpisodeDataset(
            episodes_dir, tactile_transform=_tt(SINGLE), chunk_size=2, tactile_sensors=["thumb"]
        )
    with pytest.raises(TypeError, match="tactile_transform"):
        EpisodeDataset(episodes_dir, tactile_transform="resnet18", chunk_size=2)
    with pytest.raises(ValueError, match="color_order='BGR'"):
        EpisodeDataset(episodes_dir, tactile_transform=for_encoder(SINGLE, color_order="RGB"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no episode files"):
        EpisodeDataset(tmp_path / "empty", chunk_size=2)
    write_episode(
        tmp_path / "other.hdf5",
        synthetic_episode(length=30, camera_hw=(16, 16), tactile_hw=(64, 48)),
    )
    with pytest.raises(ValueError, match="one frame size per stream"):
        EpisodeDataset([episode_path(episodes_dir, 0), tmp_path / "other.hdf5"], chunk_size=2)


def test_in_memory_episodes_serve_the_same_items_as_their_files(episodes_dir: Path) -> None:
    paths = sorted(episodes_dir.glob("*.hdf5"))
    from_files = EpisodeDataset(paths, tactile_transform=_tt(STACKED), chunk_size=4)
    in_memory = EpisodeDataset(
        [read_episode(p) for p in paths], tactile_transform=_tt(STACKED), chunk_size=4
    )
    assert len(in_memory) == len(from_files) and in_memory.tasks == from_files.tasks
    for index in (0, 5, len(from_files) - 1, (1, 3)):
        a, b = from_files[index], in_memory[index]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    tactile_only = EpisodeDataset(paths, cameras=(), tactile_transform=_tt(SINGLE))
    assert not any(k.startswith("observation.images.") for k in tactile_only[0])


# --------------------------------------------------------------------------- action modes


@given(chunk=st.integers(1, 12), t=st.integers(0, LENGTHS[1] - 1))
def test_delta_chunks_are_relative_to_the_state_at_t(
    episodes_dir: Path, chunk: int, t: int
) -> None:
    absolute = EpisodeDataset(episodes_dir, chunk_size=chunk)
    delta = EpisodeDataset(episodes_dir, chunk_size=chunk, action_mode="delta")
    assert delta.delta_dims == 7 and absolute.delta_dims == 0  # 7 joints + gripper command
    a, d = absolute[(1, t)], delta[(1, t)]
    state = a["observation.state"]
    # Joints: every step of the chunk minus the state at t (padded steps included); the gripper
    # command stays absolute; everything else is the same item.
    torch.testing.assert_close(d["action"][:, :7], a["action"][:, :7] - state[:7], rtol=0, atol=0)
    assert torch.equal(d["action"][:, 7], a["action"][:, 7])
    assert all(torch.equal(a[k], d[k]) for k in a if k != "action")


@given(chunk=st.sampled_from([1, 3, 8, 40]), dims=st.sampled_from([None, 3]))
def test_delta_stats_cover_every_valid_chunk_entry(
    episodes_dir: Path, chunk: int, dims: int | None
) -> None:
    ds = EpisodeDataset(episodes_dir, chunk_size=chunk, action_mode="delta", delta_dims=dims)
    entries = torch.cat([ds[i]["action"][~ds[i]["action_is_pad"]] for i in range(len(ds))]).double()
    stats = ds.stats()["action"]
    torch.testing.assert_close(stats["mean"].double(), entries.mean(0), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(
        stats["std"].double(), entries.std(0, correction=0), rtol=1e-4, atol=1e-6
    )
    # The state's statistics do not depend on the action mode.
    assert torch.equal(
        ds.stats()["observation.state"]["std"],
        EpisodeDataset(episodes_dir).stats()["observation.state"]["std"],
    )


def test_action_mode_arguments_are_checked(episodes_dir: Path) -> None:
    with pytest.raises(ValueError, match=r"action_mode must be one of \('absolute', 'delta'\)"):
        EpisodeDataset(episodes_dir, action_mode="relative")
    with pytest.raises(ValueError, match=r"delta_dims must be an int in .* = \[1, 8\].*got 9"):
        EpisodeDataset(episodes_dir, action_mode="delta", delta_dims=9)
