"""Patch embeddings as reshape + matmul; bf16 tokens of every encoder; the oneDNN conv probe."""

from __future__ import annotations

import warnings

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

import tactile_zoo as tz
from tactile_zoo.layers.patchify import (
    MatmulPatchConv,
    bf16_conv_relative_error,
    bf16_patch_conv_broken,
    cpu_supports_bf16,
    use_matmul_patchify,
)

pytestmark = pytest.mark.usefixtures("one_thread")

#: Tiny build overrides per registered encoder (every registered name needs one).
TINY: dict[str, dict[str, object]] = {
    "resnet18": {"img_size": (32, 32)},
    "sarl": {"img_size": (64, 64)},
    "sparsh": {"img_size": (64, 48), "embed_dim": 32, "depth": 1, "num_heads": 2},
    "t3": {"img_size": (32, 32), "embed_dim": 32, "num_heads": 2, "encoder_depth": 1},
    "unit": {
        "ch": 32,
        "ch_mult": (1, 2),
        "num_res_blocks": 1,
        "attn_resolutions": (16,),
        "resolution": 16,
        "z_channels": 4,
        "embed_dim": 4,
        "n_embed": 16,
        "img_size": (16, 20),
    },
}
TINY["sparsh_base"] = TINY["sparsh_small"] = TINY["sparsh"]
TINY["t3_medium"] = {**TINY["t3"], "trunk_depth": 1}
TINY["t3"] = TINY["t3_medium"]

needs_bf16 = pytest.mark.skipif(
    not cpu_supports_bf16(), reason="this CPU computes no correct bf16 matmul"
)


def _relative(got: torch.Tensor, ref: torch.Tensor) -> float:
    return float((got.float() - ref).norm() / ref.norm())


def test_every_registered_encoder_has_a_tiny_config() -> None:
    assert set(tz.list_encoders()) <= set(TINY), "add a tiny config for the new encoder"


@needs_bf16
@pytest.mark.parametrize("name", sorted(TINY))
def test_bf16_autocast_tokens_match_fp32(name: str) -> None:
    torch.manual_seed(0)
    enc = tz.create_encoder(name, **TINY[name]).eval()
    spec = enc.input_spec
    x = torch.rand(2, spec.channels, *spec.size)
    with torch.inference_mode():
        ref = enc(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got = enc(x)
    assert got.shape == ref.shape
    assert _relative(got, ref) <= 2e-2


@pytest.mark.parametrize("name", ["sparsh", "t3"])
def test_vit_encoders_patchify_by_matmul_with_unchanged_keys(name: str) -> None:
    enc = tz.create_encoder(name, **TINY[name])
    proj = enc.backbone.patch_embed.proj
    assert type(proj) is MatmulPatchConv
    assert "backbone.patch_embed.proj.weight" in enc.state_dict()
    assert "backbone.patch_embed.proj.bias" in enc.state_dict()


@settings(max_examples=15, deadline=None)
@given(
    batch=st.integers(1, 2),
    channels=st.integers(1, 8),
    patch=st.sampled_from([4, 14, 16]),
    grid=st.tuples(st.integers(1, 3), st.integers(1, 3)),
    extra=st.integers(0, 3),
    channels_last=st.booleans(),
)
def test_matmul_patchify_equals_the_convolution(
    batch: int,
    channels: int,
    patch: int,
    grid: tuple[int, int],
    extra: int,
    channels_last: bool,
) -> None:
    conv = nn.Conv2d(channels, 24, patch, stride=patch)
    x = torch.randn(batch, channels, grid[0] * patch + extra, grid[1] * patch + extra)
    if channels_last:
        conv = conv.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    layer = MatmulPatchConv.from_conv(conv)
    assert layer.weight is conv.weight
    with torch.no_grad():
        ref = conv(x)
        got = layer(x)
    assert got.shape == ref.shape
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize(("channels", "patch"), [(6, 16), (3, 16), (3, 14)])
def test_matmul_patchify_trains_like_the_convolution(
    channels: int, patch: int, channels_last: bool
) -> None:
    """The backward too (Sparsh's and T3's patch embeddings train when unfrozen): output and
    input, weight and bias gradients in fp32 against the convolution in fp64, as close as the
    fp32 convolution itself (measured on an AMD EPYC: every entry within 4e-7 of the largest)."""
    gen = torch.Generator().manual_seed(0)
    conv = nn.Conv2d(channels, 32, patch, stride=patch).double()
    x = torch.randn(2, channels, 3 * patch + 5, 2 * patch, generator=gen, dtype=torch.float64)
    grad = torch.randn(2, 32, 3, 2, generator=gen, dtype=torch.float64)

    def run(layer: nn.Conv2d, x: torch.Tensor) -> list[torch.Tensor]:
        layer.zero_grad(set_to_none=True)
        x = x.detach().requires_grad_(True)
        y = layer(x)
        y.backward(grad.to(y.dtype))
        assert x.grad is not None and layer.weight.grad is not None and layer.bias is not None
        assert layer.bias.grad is not None
        return [y.detach(), x.grad, layer.weight.grad, layer.bias.grad]

    reference = run(conv, x)
    fast = conv.float()
    x32 = x.float()
    if channels_last:
        fast = fast.to(memory_format=torch.channels_last)
        x32 = x32.contiguous(memory_format=torch.channels_last)
    got = run(MatmulPatchConv.from_conv(fast), x32)
    names = ("output", "grad_input", "grad_weight", "grad_bias")
    for name, g, ref in zip(names, got, reference, strict=True):
        error = float((g.double() - ref).abs().max() / ref.abs().max())
        assert error < 1e-5, (name, error)


@needs_bf16
@pytest.mark.parametrize("channels", [1, 2, 3, 4, 5, 6, 8, 12])
@pytest.mark.parametrize("patch", [14, 16])
def test_matmul_patchify_is_right_in_bf16_where_the_conv_may_not_be(
    channels: int, patch: int
) -> None:
    torch.manual_seed(channels)
    conv = nn.Conv2d(channels, 32, patch, stride=patch)
    x = torch.randn(2, channels, 3 * patch, 2 * patch)
    layer = MatmulPatchConv.from_conv(conv)
    with torch.inference_mode():
        ref = conv(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            got = layer(x)
    assert got.dtype == torch.bfloat16
    assert _relative(got, ref) <= 2e-2


def test_from_conv_refuses_convolutions_that_are_not_patchify() -> None:
    with pytest.raises(ValueError, match="kernel = stride"):
        MatmulPatchConv.from_conv(nn.Conv2d(3, 8, 3, stride=1))
    with pytest.raises(ValueError, match="kernel = stride"):
        MatmulPatchConv.from_conv(nn.Conv2d(3, 8, 4, stride=4, padding=1))
    with pytest.raises(TypeError, match="nn.Conv2d"):
        MatmulPatchConv.from_conv(nn.Linear(3, 8))  # type: ignore[arg-type]
    layer = MatmulPatchConv.from_conv(nn.Conv2d(3, 8, 4, stride=4))
    with pytest.raises(ValueError, match=r"expected \(B, 3, H, W\)"):
        layer(torch.zeros(1, 4, 8, 8))
    with pytest.raises(ValueError, match="smaller than one 4x4 patch"):
        layer(torch.zeros(1, 3, 2, 8))
    # Non-patch embeddings are left alone.
    assert use_matmul_patchify(nn.Sequential(nn.Conv2d(3, 8, 16, stride=16))) == 0


def test_bf16_patch_conv_probe_reports_the_machine_at_hand(
    record_property: pytest.RecordProperty,
) -> None:
    """Whether this machine has the oneDNN bf16 patch-conv bug (Intel AMX, torch 2.14.1): the
    library's probe must agree with a direct comparison on Sparsh's own patch embedding, and the
    finding is written to the test output so a torch upgrade that fixes it is noticed."""
    broken = bf16_patch_conv_broken()
    assert isinstance(broken, bool)
    if not cpu_supports_bf16():
        assert broken is False
        pytest.skip("this CPU computes no correct bf16 matmul; the bug cannot be probed")
    torch.manual_seed(0)
    enc = tz.create_encoder("sparsh", **TINY["sparsh"])
    conv = enc.backbone.patch_embed.proj
    x = torch.rand(1, 6, 64, 48)
    with torch.inference_mode():
        ref = F.conv2d(x, conv.weight, conv.bias, stride=16)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            direct = F.conv2d(x, conv.weight, conv.bias, stride=16)
    direct_error = _relative(direct, ref)
    assert broken == (direct_error > 2e-2), (broken, direct_error)
    finding = (
        f"oneDNN bf16 patchify Conv2d (6 channels, 16x16) on this CPU with torch "
        f"{torch.__version__}: {'WRONG' if broken else 'correct'} (relative error "
        f"{bf16_conv_relative_error():.3g}; 3 channels: {bf16_conv_relative_error(3):.3g})"
    )
    record_property("bf16_patch_conv_broken", broken)
    warnings.warn(finding, UserWarning, stacklevel=1)
