from __future__ import annotations

import pytest
import torch
from torch import nn

import tactile_zoo as tz


def test_projects_and_appends_with_modality_embeddings() -> None:
    fusion = tz.create_fusion("concat", dim=8, tactile_dim=4, num_tactile_sensors=2)
    visual, tactile = torch.randn(3, 5, 8), torch.randn(3, 6, 4)
    out = fusion(visual, tactile, torch.zeros(3, dtype=torch.bool))
    assert out.shape == (3, 11, 8)
    emb = fusion.joiner.modality_embed
    torch.testing.assert_close(out[:, :5], visual + emb[0])
    projected = fusion.proj(tactile)
    torch.testing.assert_close(out[:, 5:8], projected[:, :3] + emb[1])
    torch.testing.assert_close(out[:, 8:], projected[:, 3:] + emb[2])


def test_same_width_needs_no_projection() -> None:
    fusion = tz.create_fusion("concat", dim=8, tactile_dim=8)
    assert isinstance(fusion.proj, nn.Identity)
    assert fusion.uses_gripper_state is False


@pytest.mark.parametrize(
    "visual, tactile, closed, message",
    [
        (torch.randn(2, 5), torch.randn(2, 4, 4), torch.zeros(2), r"\(B, N, D\)"),
        (torch.randn(2, 5, 7), torch.randn(2, 4, 4), torch.zeros(2), "token dim D = 8"),
        (torch.randn(2, 5, 8), torch.randn(3, 4, 4), torch.zeros(2), "batch size 2"),
        (torch.randn(2, 5, 8), torch.randn(2, 5, 4), torch.zeros(2), "divisible by 2"),
        (torch.randn(2, 5, 8), torch.randn(2, 4, 4), torch.zeros(3), r"shape \(2,\)"),
    ],
)
def test_bad_inputs(visual, tactile, closed, message) -> None:
    fusion = tz.create_fusion("concat", dim=8, tactile_dim=4)
    with pytest.raises(ValueError, match=message):
        fusion(visual, tactile, closed)


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="tactile_dim"):
        tz.create_fusion("concat", dim=8, tactile_dim=0)
