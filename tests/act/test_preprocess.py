"""The policy's preprocessor: raw robot observations give exactly the training dataset's tensors."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.utils.data import default_collate

import tactile_zoo as tz
from tactile_zoo.act import ACTPolicy
from tactile_zoo.act.preprocess import PreprocessorConfig
from tactile_zoo.data import Episode, EpisodeDataset, read_episode
from tactile_zoo.data.hdf5 import list_episodes
from tactile_zoo.transforms import for_encoder

from .conftest import NUM_BG
from .tiny import tiny_config

pytestmark = pytest.mark.usefixtures("torch_single_thread")

# A one-block Sparsh: background-subtracted frames [t, t - 4] stacked, the hardest pipeline.
TINY_SPARSH = {"img_size": [32, 32], "embed_dim": 32, "depth": 1, "num_heads": 2}


def _policy(**config: Any) -> ACTPolicy:
    obs = tz.build(
        "sparsh",
        cameras=("wrist", "side"),
        dim=32,
        encoder_kwargs=TINY_SPARSH,
        vision_pretrained=False,
    )
    return ACTPolicy(
        tiny_config(**config),
        obs,
        action_dim=8,
        state_dim=8,
        preprocessor=PreprocessorConfig(num_background_frames=NUM_BG),
    ).eval()


def _dataset(policy: ACTPolicy, root: Path) -> EpisodeDataset:
    tactile = functools.partial(
        for_encoder, policy.obs_encoder.tactile_encoder, num_background_frames=NUM_BG
    )
    return EpisodeDataset(root, tactile_transform=tactile, chunk_size=policy.config.chunk_size)


def _raw(ep: Episode, t: int) -> dict[str, Any]:
    """Step ``t`` as a robot delivers it: uint8 HxWx3 frames (tactile in BGR), numpy state."""
    obs: dict[str, Any] = {f"observation.images.{c}": v[t] for c, v in ep.images.items()}
    obs.update({f"observation.tactile.{s}": v[t] for s, v in ep.tactile.items()})
    obs["observation.state"] = ep.qpos[t]
    obs["observation.gripper_closed"] = ep.gripper_closed[t]
    return obs


def _start_episode(policy: ACTPolicy, ep: Episode) -> None:
    policy.reset()
    for t in range(NUM_BG):
        ready = policy.preprocessor.add_blank(_raw(ep, t))
    assert ready


def test_raw_frames_fed_one_by_one_equal_the_dataset_items(synthetic_dir: Path) -> None:
    policy = _policy()
    ds = _dataset(policy, synthetic_dir)
    for e, path in enumerate(list_episodes(synthetic_dir)):  # the reset between episodes too
        ep = read_episode(path)
        _start_episode(policy, ep)
        for t in range(len(ep)):
            out, item = policy.preprocessor(_raw(ep, t)), ds[(e, t)]
            assert set(out) == {k for k in item if k.startswith("observation.")}
            for key, value in out.items():
                assert value.shape == (1, *item[key].shape), key
                assert value.dtype == item[key].dtype, key
                torch.testing.assert_close(value[0], item[key], rtol=0, atol=1e-6, msg=key)


def test_select_action_on_raw_observations_equals_the_model_ready_path(
    synthetic_dir: Path,
) -> None:
    policy = _policy(temporal_ensemble_coeff=0.1)
    ds = _dataset(policy, synthetic_dir)
    policy.set_normalization(ds.stats())
    ep = read_episode(list_episodes(synthetic_dir)[1])
    _start_episode(policy, ep)
    raw = torch.cat([policy.select_action(_raw(ep, t)) for t in range(12)])
    policy.reset()
    ready = torch.cat(
        [policy.select_action_from_batch(default_collate([ds[(1, t)]])) for t in range(12)]
    )
    assert raw.shape == (12, 8)
    torch.testing.assert_close(raw, ready, rtol=0, atol=1e-5)


def test_cameras_are_resized_to_the_training_size(synthetic_dir: Path) -> None:
    policy = _policy()
    ep = read_episode(list_episodes(synthetic_dir)[0])
    policy.predict_action_chunk(default_collate([_dataset(policy, synthetic_dir)[0]]))
    _start_episode(policy, ep)
    raw = _raw(ep, 10)
    big = np.repeat(np.repeat(raw["observation.images.wrist"], 2, axis=0), 2, axis=1)
    out = policy.preprocessor({**raw, "observation.images.wrist": big})
    image = out["observation.images.wrist"]
    assert image.shape == (1, 3, 24, 32)  # the size recorded in config.input_shapes
    expected = F.interpolate(
        torch.from_numpy(big).permute(2, 0, 1)[None].float() / 255,
        size=(24, 32),
        mode="bilinear",
        antialias=True,
    )
    torch.testing.assert_close(image, expected)
    assert policy.select_action({**raw, "observation.images.wrist": big}).shape == (1, 8)


def test_preprocessor_settings_are_saved_with_the_policy(
    synthetic_dir: Path, tmp_path: Path
) -> None:
    policy = _policy()
    policy.preprocessor = type(policy.preprocessor)(
        policy.obs_encoder,
        policy.config,
        PreprocessorConfig(tactile_color_order="RGB", num_background_frames=3),
    )
    policy.save_pretrained(tmp_path / "policy")
    saved = json.loads((tmp_path / "policy" / "config.json").read_text())["kwargs"]
    assert saved["preprocessor"] == {"tactile_color_order": "RGB", "num_background_frames": 3}
    loaded = ACTPolicy.from_pretrained(tmp_path / "policy")
    assert loaded.preprocessor.config == policy.preprocessor.config
    stream = loaded.preprocessor.streams["left"]
    assert stream.pipeline.color_order == "RGB" and stream.pipeline.num_background_frames == 3


def test_raw_observation_errors_say_what_to_do(synthetic_dir: Path) -> None:
    policy = _policy()
    ep = read_episode(list_episodes(synthetic_dir)[0])
    policy.reset()
    policy.preprocessor.add_blank(_raw(ep, 0))
    assert not policy.preprocessor.ready
    with pytest.raises(ValueError, match=r"observation.tactile.left: no background yet \(1 of 6"):
        policy.select_action(_raw(ep, 1))
    _start_episode(policy, ep)
    raw = _raw(ep, 7)
    with pytest.raises(KeyError, match=r"missing \['observation.state'\]"):
        policy.preprocessor({k: v for k, v in raw.items() if k != "observation.state"})
    with pytest.raises(ValueError, match=r"observation.tactile.right: .*uint8 \(H, W, 3\)"):
        policy.preprocessor(
            {**raw, "observation.tactile.right": raw["observation.tactile.right"][None]}
        )
    with pytest.raises(ValueError, match="num_background_frames must be a positive int"):
        PreprocessorConfig(num_background_frames=0)
