"""The transformer layers' CPU dropout: the distribution and gradient of ``nn.Dropout``."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from tactile_zoo.act.layers import Dropout, MultiHeadAttention, cpu_dropout


def test_cpu_dropout_keeps_one_minus_p_and_preserves_the_mean() -> None:
    torch.manual_seed(0)
    x = torch.ones(200_000)
    out = cpu_dropout(x, 0.1)
    kept = out != 0
    # 200k Bernoulli(0.9) draws: the kept fraction's standard error is 6.7e-4.
    assert abs(kept.float().mean().item() - 0.9) < 4e-3
    assert torch.allclose(out[kept], torch.full_like(out[kept], 65536 / (65536 - 6554)))
    assert abs(out.mean().item() - 1.0) < 5e-3


def test_cpu_dropout_mask_is_uniform_over_positions_and_seeded() -> None:
    # Every 16-bit slice of a 64-bit word must be uniform, so no position mod 4 is favoured.
    torch.manual_seed(1)
    kept = cpu_dropout(torch.ones(400_000), 0.5) != 0
    fractions = kept.view(-1, 4).float().mean(0)
    assert (fractions - 0.5).abs().max() < 6e-3, fractions
    torch.manual_seed(1)
    assert torch.equal(cpu_dropout(torch.ones(400_000), 0.5) != 0, kept)


def test_cpu_dropout_gradient_is_the_mask_times_the_scale() -> None:
    torch.manual_seed(2)
    x = torch.randn(3, 5, 7, requires_grad=True)
    out = cpu_dropout(x, 0.3)
    out.sum().backward()
    assert x.grad is not None
    expected = (out != 0).float() * (65536 / (65536 - round(0.3 * 65536)))
    assert torch.allclose(x.grad, expected)


def test_cpu_dropout_refuses_bad_p_and_dropout_is_identity_in_eval() -> None:
    with pytest.raises(ValueError, match=r"p must be in \[0, 1\)"):
        cpu_dropout(torch.ones(3), 1.0)
    layer = Dropout(0.5).eval()
    x = torch.randn(10)
    assert torch.equal(layer(x), x)
    assert isinstance(layer, nn.Dropout)


def test_attention_training_path_matches_sdpa_without_dropout() -> None:
    # With dropout 0 the spelled-out CPU path is not taken; with p > 0 and every mask kept
    # (p tiny -> rounds to 0 dropped codes) it must equal the fused kernel.
    torch.manual_seed(3)
    attn = MultiHeadAttention(16, 2, dropout=1e-9).train()
    q, v = torch.randn(2, 5, 16), torch.randn(2, 5, 16)
    pad = torch.tensor([[False] * 4 + [True], [False] * 5])
    manual = attn(q, q, v, pad)
    attn.dropout = 0.0
    fused = attn(q, q, v, pad)
    assert torch.allclose(manual, fused, atol=1e-5)
