"""Property-based shape contracts of every registered encoder and fusion.

Hypothesis draws batch sizes and token grids; pixel sizes follow from each encoder's stride.
A newly registered component fails ``test_every_component_has_a_contract_case`` until it is
added to the tables below.
"""

from __future__ import annotations

from functools import cache

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import tactile_zoo as tz

# name -> (tiny architecture overrides, pixels per token along H and W, or None when the
# encoder only accepts its configured input size)
ENCODER_CASES: dict[str, tuple[dict, int | None]] = {
    "resnet18": ({"img_size": (64, 64)}, 32),
    # Sparsh: fixed sine PE built per grid, so any multiple of 16 works; T3: fixed 224 input.
    "sparsh": ({"img_size": (32, 32), "embed_dim": 32, "depth": 1, "num_heads": 2}, 16),
    "sparsh_base": ({"img_size": (32, 32), "embed_dim": 32, "depth": 1, "num_heads": 2}, 16),
    "sparsh_small": ({"img_size": (32, 32), "embed_dim": 32, "depth": 1, "num_heads": 2}, 16),
    "t3": ({"embed_dim": 32, "num_heads": 2, "encoder_depth": 1, "trunk_depth": 1}, None),
    "t3_medium": ({"embed_dim": 32, "num_heads": 2, "encoder_depth": 1, "trunk_depth": 1}, None),
    # UniT: pixels per token = 2 ** (len(ch_mult) - 1); attention at nominal resolution 16.
    # ch_mult starts at 2 so that GroupNorm(32) has two channels per group on a 1x1 latent.
    "unit": (
        {
            "ch": 32,
            "ch_mult": (2, 4),
            "num_res_blocks": 1,
            "attn_resolutions": (16,),
            "resolution": 16,
            "z_channels": 4,
            "embed_dim": 4,
            "n_embed": 16,
            "img_size": (16, 16),
        },
        2,
    ),
    "sarl": ({"img_size": (64, 64)}, 32),
}

# name -> extra constructor arguments for a tiny instance
FUSION_CASES: dict[str, dict] = {
    "concat": {},
    "film": {"hidden_dim": 8},
    "gca": {"num_heads": 2},
    "clip_r": {},
    "clip_t": {},
}


def test_every_component_has_a_contract_case() -> None:
    assert set(tz.list_encoders()) == set(ENCODER_CASES)
    assert set(tz.list_fusions()) == set(FUSION_CASES)


@cache
def _encoder(name: str) -> torch.nn.Module:
    overrides, _ = ENCODER_CASES[name]
    return tz.create_encoder(name, **overrides).eval()


def _input_hw(name: str, grid: tuple[int, int]) -> tuple[int, int]:
    encoder = _encoder(name)
    _, stride = ENCODER_CASES[name]
    if stride is None:
        return encoder.input_spec.size
    return (grid[0] * stride, grid[1] * stride)


@pytest.mark.parametrize("name", sorted(ENCODER_CASES))
@given(batch=st.integers(1, 3), grid=st.tuples(st.integers(1, 4), st.integers(1, 4)))
def test_encoder_token_shapes(name: str, batch: int, grid: tuple[int, int]) -> None:
    encoder = _encoder(name)
    hw = _input_hw(name, grid)
    x = torch.rand(batch, encoder.input_spec.channels, *hw)
    with torch.no_grad():
        tokens = encoder(x)
    token_grid = encoder.token_grid(hw)
    assert tokens.dim() == 3 and tokens.shape[0] == batch
    assert tokens.shape[2] == encoder.embed_dim
    if token_grid is not None:
        assert tokens.shape[1] == encoder.num_prefix_tokens + token_grid[0] * token_grid[1]
    assert torch.isfinite(tokens).all()


@pytest.mark.parametrize("name", sorted(FUSION_CASES))
@given(
    batch=st.integers(1, 3),
    num_visual=st.integers(1, 12),
    tokens_per_sensor=st.integers(1, 6),
    sensors=st.integers(1, 3),
    dims=st.sampled_from([(16, 16), (16, 24), (32, 8)]),
)
def test_fusion_output_shapes(
    name: str,
    batch: int,
    num_visual: int,
    tokens_per_sensor: int,
    sensors: int,
    dims: tuple[int, int],
) -> None:
    dim, tactile_dim = dims
    fusion = tz.create_fusion(
        name, dim=dim, tactile_dim=tactile_dim, num_tactile_sensors=sensors, **FUSION_CASES[name]
    )
    visual = torch.randn(batch, num_visual, dim)
    tactile = torch.randn(batch, sensors * tokens_per_sensor, tactile_dim)
    closed = torch.rand(batch) > 0.5
    out = fusion(visual, tactile, closed)
    expected = fusion.output_tokens(num_visual, sensors * tokens_per_sensor)
    assert out.shape == (batch, expected, dim)


@pytest.mark.parametrize("encoder_name", sorted(ENCODER_CASES))
@pytest.mark.parametrize("fusion_name", sorted(FUSION_CASES))
@settings(max_examples=4)  # encoders x fusions pairs: keep the suite within its time budget
@given(batch=st.integers(1, 2), grid=st.tuples(st.integers(1, 3), st.integers(1, 3)))
def test_build_shapes(
    encoder_name: str, fusion_name: str, batch: int, grid: tuple[int, int]
) -> None:
    overrides, _ = ENCODER_CASES[encoder_name]
    model = _built(encoder_name, fusion_name)
    hw = _input_hw(encoder_name, grid)
    channels = model.tactile_encoder.input_spec.channels
    obs = {
        "observation.images.wrist": torch.rand(batch, 3, 32 * grid[0], 32 * grid[1]),
        "observation.tactile.left": torch.rand(batch, channels, *hw),
        "observation.tactile.right": torch.rand(batch, channels, *hw),
        "observation.gripper_closed": torch.rand(batch) > 0.5,
    }
    with torch.no_grad():
        tokens, pos = model(obs)
    assert tokens.shape[0] == batch and tokens.shape[2] == 32
    assert pos.shape == (1, tokens.shape[1], 32)
    groups = model.token_groups
    assert list(groups) == ["camera.wrist", "tactile.left", "tactile.right"]
    assert groups["camera.wrist"] == slice(0, grid[0] * grid[1])
    assert groups["tactile.right"].stop == tokens.shape[1]


@cache
def _built(encoder_name: str, fusion_name: str) -> tz.ObservationEncoder:
    overrides, _ = ENCODER_CASES[encoder_name]
    return tz.build(
        encoder_name,
        fusion_name,
        cameras=("wrist",),
        dim=32,
        vision_pretrained=False,
        encoder_kwargs=overrides,
        fusion_kwargs=FUSION_CASES[fusion_name],
    ).eval()
