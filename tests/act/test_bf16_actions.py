"""bf16 deployment copies of tiny policies, one per registered encoder, against fp32 actions."""

from __future__ import annotations

import pytest
import torch

import tactile_zoo as tz
from tactile_zoo.act import ACTPolicy
from tactile_zoo.layers.patchify import cpu_supports_bf16

from ..layers.test_patchify import TINY
from .tiny import ACTION_DIM, DIM, STATE_DIM, tiny_config

pytestmark = [
    pytest.mark.usefixtures("torch_single_thread"),
    pytest.mark.skipif(not cpu_supports_bf16(), reason="this CPU computes no correct bf16 matmul"),
]


def _policy(encoder: str) -> ACTPolicy:
    torch.manual_seed(0)
    obs = tz.build(
        encoder,
        "concat",
        cameras=("wrist",),
        dim=DIM,
        vision_pretrained=False,
        encoder_kwargs=TINY[encoder],
    )
    policy = ACTPolicy(tiny_config(), obs, action_dim=ACTION_DIM, state_dim=STATE_DIM)
    g = torch.Generator().manual_seed(1)
    policy.set_normalization(
        {
            "observation.state": {"mean": torch.zeros(STATE_DIM), "std": torch.ones(STATE_DIM)},
            "action": {
                "mean": torch.randn(ACTION_DIM, generator=g),
                "std": torch.rand(ACTION_DIM, generator=g) + 0.5,
            },
        }
    )
    return policy.eval()


def _batch(policy: ACTPolicy) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(2)
    batch = {"observation.images.wrist": torch.rand(1, 3, 32, 32, generator=g)}
    spec = policy.obs_encoder.tactile_encoder.input_spec
    for sensor in policy.obs_encoder.tactile_sensors:
        batch[f"observation.tactile.{sensor}"] = torch.rand(
            1, spec.channels, *spec.size, generator=g
        )
    batch["observation.gripper_closed"] = torch.ones(1, dtype=torch.bool)
    batch["observation.state"] = torch.randn(1, STATE_DIM, generator=g)
    return batch


@pytest.mark.parametrize("encoder", ["resnet18", "sarl", "sparsh", "t3", "unit"])
def test_bf16_copy_actions_within_1e_2_normalised_of_fp32(encoder: str) -> None:
    policy = _policy(encoder)
    batch = _batch(policy)
    policy.fast_inference = False
    reference = policy.predict_action_chunk(batch)
    low = policy.fused_for_inference(dtype=torch.bfloat16)
    low.fast_inference = False  # the bf16 computation itself, not its checked fallback
    deviation = ((low.predict_action_chunk(batch) - reference) / policy.action_std).abs().max()
    assert 0 < float(deviation) <= 1e-2
    # The self-check agrees: the copy serves its bf16 result.
    low.fast_inference = True
    low.predict_action_chunk(batch)
    assert low._default_path.fallback is None
