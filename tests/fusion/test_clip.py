"""The CLIP-R / CLIP-T fusion layer (its pretraining is tested in tests/training/test_clip.py)."""

from __future__ import annotations

import logging

import pytest
import torch

import tactile_zoo as tz


@pytest.mark.parametrize("name", ["clip_r", "clip_t"])
def test_projection_is_frozen_and_joins_like_concat(name: str) -> None:
    fusion = tz.create_fusion(name, dim=8, tactile_dim=4, num_tactile_sensors=2)
    assert not any(p.requires_grad for p in fusion.proj.parameters())
    assert fusion.joiner.modality_embed.requires_grad
    assert fusion.freezes_tactile_encoder and not fusion.uses_gripper_state
    out = fusion(torch.randn(3, 5, 8), torch.randn(3, 6, 4), torch.zeros(3))
    assert out.shape == (3, 11, 8)


def test_untrained_projection_warns(caplog: pytest.LogCaptureFixture) -> None:
    fusion = tz.create_fusion("clip_r", dim=8, tactile_dim=4, num_tactile_sensors=1)
    with caplog.at_level(logging.WARNING, logger="tactile_zoo.fusion.clip"):
        out = fusion(torch.randn(2, 3, 8), torch.randn(2, 2, 4), torch.zeros(2))
    assert out.shape == (2, 5, 8)
    assert "never contrastively pretrained" in caplog.text
