"""Tiny ACT policies and batches shared by the ACT tests (a few ms per forward on CPU)."""

from __future__ import annotations

import torch

import tactile_zoo as tz
from tactile_zoo.act import ACTConfig, ACTPolicy
from tactile_zoo.act.preprocess import PreprocessorConfig

CHUNK = 8
ACTION_DIM = 3
STATE_DIM = 4
DIM = 32


def tiny_config(**overrides: object) -> ACTConfig:
    """ACT with D=32, 2 heads, one layer everywhere and chunk 8."""
    values: dict[str, object] = {
        "chunk_size": CHUNK,
        "dim_model": DIM,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "n_vae_encoder_layers": 1,
        "latent_dim": 4,
    }
    values.update(overrides)
    return ACTConfig(**values)  # type: ignore[arg-type]


def tiny_policy(
    *,
    cameras: tuple[str, ...] = ("wrist",),
    tactile: bool = True,
    frozen_tactile: bool = False,
    **overrides: object,
) -> ACTPolicy:
    """A tiny policy over one camera and (optionally) two ResNet-18 tactile sensors."""
    encoder_kwargs = {"img_size": (32, 32), "frozen_in_policy": frozen_tactile}
    obs = tz.build(
        "resnet18" if tactile else None,
        cameras=cameras,
        dim=DIM,
        vision_pretrained=False,
        encoder_kwargs=encoder_kwargs if tactile else None,
    )
    return ACTPolicy(tiny_config(**overrides), obs, action_dim=ACTION_DIM, state_dim=STATE_DIM)


def station_policy(
    cameras: tuple[str, ...] = ("front",),
    *,
    action_dim: int = 8,
    state_dim: int = 8,
    num_background_frames: int = 2,
    **overrides: object,
) -> ACTPolicy:
    """A tiny policy for rollouts on a station: ``cameras`` and two ResNet-18 DIGITs at 32x32,
    background frames for the tactile subtraction. The defaults are an FR3 station's layout
    (7 joints + gripper in, 8 targets out). ``overrides`` go to :func:`tiny_config` (e.g.
    ``n_action_steps=8, temporal_ensemble_coeff=None`` for chunked execution)."""
    obs = tz.build(
        "resnet18",
        cameras=cameras,
        dim=DIM,
        vision_pretrained=False,
        encoder_kwargs={"img_size": (32, 32)},
    )
    return ACTPolicy(
        tiny_config(**overrides),
        obs,
        action_dim=action_dim,
        state_dim=state_dim,
        preprocessor=PreprocessorConfig(num_background_frames=num_background_frames),
    )


def tiny_batch(
    policy: ACTPolicy,
    batch: int = 2,
    *,
    hw: tuple[int, int] = (32, 32),
    tactile_hw: tuple[int, int] | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """A batch with every key the policy reads, as a default-collated EpisodeDataset batch.

    Camera images are ``hw`` pixels, tactile frames ``tactile_hw`` (default: ``hw``).
    """
    g = generator
    out: dict[str, torch.Tensor] = {}
    for cam in policy.obs_encoder.cameras:
        out[f"observation.images.{cam}"] = torch.rand(batch, 3, *hw, generator=g)
    for sensor in policy.obs_encoder.tactile_sensors:
        out[f"observation.tactile.{sensor}"] = torch.rand(
            batch, 3, *(tactile_hw or hw), generator=g
        )
    out["observation.gripper_closed"] = torch.rand(batch, generator=g) > 0.5
    out["observation.state"] = torch.randn(batch, policy.state_dim, generator=g)
    k = policy.config.chunk_size
    out["action"] = torch.randn(batch, k, policy.action_dim, generator=g)
    pad = torch.zeros(batch, k, dtype=torch.bool)
    pad[0, k - 3 :] = True  # the first sample's episode ends inside the chunk
    out["action_is_pad"] = pad
    return out
