from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import tactile_zoo as tz
from tactile_zoo.encoders.unit import UniTConfig, UniTEncoder
from tactile_zoo.hub import CheckpointMismatchError

from ..conftest import GOLDENS_DIR

GOLDEN = GOLDENS_DIR / "unit"

TINY = {
    "ch": 32,
    "ch_mult": (1, 2),
    "num_res_blocks": 1,
    "attn_resolutions": (16,),
    "resolution": 16,
    "z_channels": 4,
    "embed_dim": 4,
    "n_embed": 16,
    "img_size": (16, 20),
}


def _golden_kwargs() -> dict:
    cfg = json.loads((GOLDEN / "config.json").read_text())
    return {**cfg["ddconfig"], "embed_dim": cfg["embed_dim"], "n_embed": cfg["n_embed"]}


def test_golden_latent_through_the_public_call() -> None:
    enc = tz.create_encoder("unit", checkpoint=GOLDEN / "vqgan.ckpt", **_golden_kwargs()).eval()
    io = load_file(str(GOLDEN / "io.safetensors"))
    with torch.no_grad():
        latent = enc.forward_map(io["input"])
        tokens = enc(io["input"])
    assert latent.shape == io["latent"].shape == (1, 3, 16, 20)
    assert (latent - io["latent"]).abs().max().item() <= 1e-4
    # Tokens are the same latent flattened row-major.
    assert torch.equal(tokens, latent.flatten(2).transpose(1, 2))
    assert enc.token_grid((128, 160)) == (16, 20)


def _manifest_state() -> dict[str, torch.Tensor]:
    manifest = json.loads((GOLDEN / "released_key_manifest.json").read_text())
    state: dict[str, torch.Tensor] = {}
    for prefix in ("encoder", "quant_conv", "quantize"):
        for key, shape in manifest[prefix]:
            full = key if key.startswith(f"{prefix}.") else f"{prefix}.{key}"
            # A stride-0 view of one zero: the saved file stays tiny, the values are all zero.
            state[full] = torch.zeros(()).expand(*shape)
    return state


def test_released_manifest_loads_strictly_into_the_default_unit(tmp_path: Path) -> None:
    manifest = json.loads((GOLDEN / "released_key_manifest.json").read_text())
    defaults = UniTConfig()
    ddconfig = manifest["ddconfig"]
    for field in ("ch", "num_res_blocks", "resolution", "z_channels", "in_channels", "double_z"):
        assert getattr(defaults, field) == ddconfig[field], field
    assert list(defaults.ch_mult) == ddconfig["ch_mult"]
    assert list(defaults.attn_resolutions) == ddconfig["attn_resolutions"]

    state = _manifest_state()
    # A Lightning checkpoint of the whole VQModel: decoder, post_quant_conv and the loss too.
    state.update(
        {
            "decoder.conv_in.weight": torch.zeros(512, 3, 3, 3),
            "decoder.conv_out.bias": torch.zeros(3),
            "post_quant_conv.weight": torch.zeros(3, 3, 1, 1),
            "post_quant_conv.bias": torch.zeros(3),
            "loss.logvar": torch.zeros(()),
            "loss.perceptual_loss.net.slice1.0.weight": torch.zeros(64, 3, 3, 3),
            "loss.discriminator.main.0.weight": torch.zeros(64, 3, 4, 4),
        }
    )
    ckpt = tmp_path / "unit.ckpt"
    torch.save({"state_dict": state, "epoch": 3, "global_step": 1000}, ckpt)
    enc = tz.create_encoder("unit", checkpoint=ckpt)
    assert all(v.abs().sum() == 0 for v in enc.state_dict().values())
    assert enc.quantize.embedding.weight.shape == (1024, 3)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda s: s.update({"encoder.extra.weight": torch.zeros(1)}), "unexpected"),
        (lambda s: s.update({"ema.decay": torch.zeros(())}), "unexpected"),
        (lambda s: s.pop("encoder.down.3.attn.0.q.weight"), "missing"),
        (lambda s: s.pop("quantize.embedding.weight"), "missing"),
    ],
)
def test_anything_else_fails_strictly(tmp_path: Path, mutate, message: str) -> None:
    state = _manifest_state()
    mutate(state)
    ckpt = tmp_path / "bad.ckpt"
    torch.save({"state_dict": state}, ckpt)
    with pytest.raises(CheckpointMismatchError, match=message):
        tz.create_encoder("unit", checkpoint=ckpt)


def test_pretrained_true_explains_the_google_drive_checkpoint() -> None:
    with pytest.raises(ValueError, match=r"Google Drive.*checkpoint="):
        tz.create_encoder("unit", pretrained=True, **TINY)


def test_attention_placement_follows_the_resolution_config_not_the_input() -> None:
    with torch.device("meta"):
        released = UniTEncoder(UniTConfig())
        no_attn = UniTEncoder(UniTConfig(resolution=240))
    attn_levels = sorted(
        {k.split(".")[2] for k in released.state_dict() if ".attn." in k and "down" in k}
    )
    assert attn_levels == ["3"]
    assert not any(".attn." in k and "down" in k for k in no_attn.state_dict())
    # The middle attention block always exists.
    assert "encoder.mid.attn_1.q.weight" in no_attn.state_dict()


def test_config_options_show_in_the_input_spec() -> None:
    enc = tz.create_encoder("unit", input_range=(-1, 1), **TINY)
    assert enc.input_spec.value_range == (-1.0, 1.0)
    assert enc.input_spec.size == (16, 20)
    assert enc.input_spec.color_order == "BGR" and enc.input_spec.needs_background
    assert enc.frozen_in_policy and enc.embed_dim == 4 and enc.num_prefix_tokens == 0
    with pytest.raises(ValueError, match=r"\(0, 1\) or \(-1, 1\)"):
        tz.create_encoder("unit", input_range=(0, 255), **TINY)
    with pytest.raises(ValueError, match="multiple of 32"):
        tz.create_encoder("unit", **{**TINY, "ch": 48})
    with pytest.raises(ValueError, match="double_z"):
        tz.create_encoder("unit", double_z=True, **TINY)


@pytest.mark.parametrize("hw", [(16, 20), (17, 23), (9, 8)])
def test_token_grid_matches_the_map_for_odd_sizes(hw: tuple[int, int]) -> None:
    enc = tz.create_encoder("unit", **{**TINY, "ch_mult": (1, 1, 2)}).eval()
    with torch.no_grad():
        latent = enc.forward_map(torch.rand(2, 3, *hw))
    assert tuple(latent.shape[-2:]) == enc.token_grid(hw)


def test_rejects_bad_inputs() -> None:
    enc = tz.create_encoder("unit", **TINY)
    with pytest.raises(ValueError, match="3 channels"):
        enc(torch.rand(1, 6, 16, 20))
    with pytest.raises(TypeError, match="uint8"):
        enc(torch.zeros(1, 3, 16, 20, dtype=torch.uint8))
    with pytest.raises(ValueError, match=">= 2"):
        enc(torch.rand(1, 3, 1, 20))


def test_quantisation_picks_the_nearest_code_with_straight_through_gradients() -> None:
    enc = tz.create_encoder("unit", **TINY)
    with torch.no_grad():
        enc.quantize.embedding.weight.normal_()
    z = torch.randn(2, 4, 3, 5, requires_grad=True)
    z_q, idx = enc.quantize_latent(z)
    codes = enc.quantize.embedding.weight
    flat = z.detach().permute(0, 2, 3, 1).reshape(-1, 4)
    expected = torch.cdist(flat, codes).argmin(1).view(2, 3, 5)
    assert torch.equal(idx, expected)
    assert torch.allclose(z_q, codes[idx].permute(0, 3, 1, 2), atol=1e-6)
    z_q.sum().backward()
    assert torch.equal(z.grad, torch.ones_like(z))


def test_save_pretrained_round_trip(tmp_path: Path) -> None:
    enc = tz.create_encoder("unit", **TINY).eval()
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    enc.save_pretrained(tmp_path / "unit")
    loaded = tz.from_pretrained(tmp_path / "unit").eval()
    x = torch.rand(2, 3, 16, 20)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))


@pytest.mark.slow
def test_full_size_forward() -> None:
    enc = tz.create_encoder("unit").eval()
    assert enc.input_spec.size == (128, 160)
    with torch.no_grad():
        tokens = enc(torch.rand(2, 3, 128, 160))
    assert tokens.shape == (2, 16 * 20, 3)
    assert torch.isfinite(tokens).all()
