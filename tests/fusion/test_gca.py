from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

import tactile_zoo as tz


def _concat_twin(fusion: torch.nn.Module, dim: int, tactile_dim: int, sensors: int):
    concat = tz.create_fusion(
        "concat", dim=dim, tactile_dim=tactile_dim, num_tactile_sensors=sensors
    )
    concat.proj.load_state_dict(fusion.proj.state_dict())
    concat.joiner.load_state_dict(fusion.joiner.state_dict())
    return concat


@given(
    batch=st.integers(1, 3),
    num_visual=st.integers(1, 6),
    per_sensor=st.integers(1, 4),
    sensors=st.integers(1, 3),
    dims=st.sampled_from([(8, 8), (8, 12), (16, 4)]),
)
def test_identity_on_tactile_tokens_at_init(
    batch: int, num_visual: int, per_sensor: int, sensors: int, dims: tuple[int, int]
) -> None:
    dim, tactile_dim = dims
    fusion = tz.create_fusion(
        "gca", dim=dim, tactile_dim=tactile_dim, num_tactile_sensors=sensors, num_heads=2
    )
    visual = torch.randn(batch, num_visual, dim)
    tactile = torch.randn(batch, sensors * per_sensor, tactile_dim)
    closed = torch.zeros(batch, dtype=torch.bool)
    out = fusion(visual, tactile, closed)
    assert torch.equal(
        out, _concat_twin(fusion, dim, tactile_dim, sensors)(visual, tactile, closed)
    )
    emb = fusion.joiner.modality_embed
    projected = fusion.proj(tactile).reshape(batch, sensors, per_sensor, dim)
    assert torch.equal(out[:, num_visual:], (projected + emb[1:, None, :]).reshape(batch, -1, dim))


def test_one_step_moves_the_gate_then_the_attention() -> None:
    torch.manual_seed(0)
    fusion = tz.create_fusion("gca", dim=8, tactile_dim=8, num_tactile_sensors=1, num_heads=2)
    before = {k: v.clone() for k, v in fusion.state_dict().items()}
    visual, tactile = torch.randn(4, 5, 8), torch.randn(4, 3, 8)
    closed = torch.zeros(4, dtype=torch.bool)
    # A target built from the visual tokens: only the cross-attention update can reach it.
    target = fusion(visual, tactile, closed).detach().clone()
    target[:, 5:] += visual.mean(dim=1, keepdim=True)
    opt = torch.optim.Adam(fusion.parameters(), lr=1e-2)
    torch.nn.functional.mse_loss(fusion(visual, tactile, closed), target).backward()
    assert fusion.gate.grad is not None and fusion.gate.grad.abs() > 0
    opt.step()
    assert fusion.gate.item() != 0.0
    opt.zero_grad()
    torch.nn.functional.mse_loss(fusion(visual, tactile, closed), target).backward()
    opt.step()
    assert not torch.equal(fusion.attn.in_proj_weight, before["attn.in_proj_weight"])
    assert not torch.equal(fusion.norm.weight, before["norm.weight"])


def test_gated_update_and_attention_weights() -> None:
    torch.manual_seed(1)
    heads, dim = 2, 8
    fusion = tz.create_fusion(
        "gca", dim=dim, tactile_dim=4, num_tactile_sensors=2, num_heads=heads
    ).eval()
    with torch.no_grad():
        fusion.gate.fill_(0.7)
    visual, tactile = torch.randn(3, 5, dim), torch.randn(3, 6, 4)
    fusion.record_attention = True
    out = fusion(visual, tactile, torch.zeros(3, dtype=torch.bool))
    attn = fusion.last_attention
    assert attn is not None and attn.shape == (3, heads, 6, 5)
    torch.testing.assert_close(attn.sum(-1), torch.ones(3, heads, 6))

    # Reference: queries from the normalised tactile stream, keys and values from the visual one.
    x = fusion.proj(tactile)
    w_q, w_k, w_v = fusion.attn.in_proj_weight.chunk(3)
    b_q, b_k, b_v = fusion.attn.in_proj_bias.chunk(3)
    q = (fusion.norm(x) @ w_q.T + b_q).reshape(3, 6, heads, dim // heads).transpose(1, 2)
    k = (visual @ w_k.T + b_k).reshape(3, 5, heads, dim // heads).transpose(1, 2)
    v = (visual @ w_v.T + b_v).reshape(3, 5, heads, dim // heads).transpose(1, 2)
    weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dim // heads), dim=-1)
    torch.testing.assert_close(attn, weights)
    update = (weights @ v).transpose(1, 2).reshape(3, 6, dim) @ fusion.attn.out_proj.weight.T
    update = update + fusion.attn.out_proj.bias
    emb = fusion.joiner.modality_embed
    gated = (x + math.tanh(0.7) * update).reshape(3, 2, 3, dim) + emb[1:, None, :]
    torch.testing.assert_close(out[:, 5:], gated.reshape(3, 6, dim))

    # Permuting the visual tokens permutes the attention columns and leaves the update alone.
    perm = torch.randperm(5)
    out_perm = fusion(visual[:, perm], tactile, torch.zeros(3, dtype=torch.bool))
    torch.testing.assert_close(fusion.last_attention, attn[..., perm])
    torch.testing.assert_close(out_perm[:, 5:], out[:, 5:])

    fusion.record_attention = False
    fusion(visual, tactile, torch.zeros(3, dtype=torch.bool))
    assert fusion.last_attention is None


def test_ignores_the_gripper_state() -> None:
    fusion = tz.create_fusion("gca", dim=8, tactile_dim=8, num_tactile_sensors=1, num_heads=2)
    with torch.no_grad():
        fusion.gate.fill_(1.0)
    visual, tactile = torch.randn(2, 3, 8), torch.randn(2, 2, 8)
    assert fusion.uses_gripper_state is False
    a = fusion(visual, tactile, torch.tensor([True, True]))
    b = fusion(visual, tactile, torch.tensor([False, False]))
    assert torch.equal(a, b)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"dim": 10, "num_heads": 4}, "divisible by num_heads"), ({"num_heads": 0}, "num_heads")],
)
def test_bad_config(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        tz.create_fusion("gca", **{"dim": 8, "tactile_dim": 4, **kwargs})


def test_bad_inputs() -> None:
    fusion = tz.create_fusion("gca", dim=8, tactile_dim=4, num_heads=2)
    with pytest.raises(ValueError, match="token dim D = 4"):
        fusion(torch.randn(2, 3, 8), torch.randn(2, 4, 5), torch.zeros(2))
