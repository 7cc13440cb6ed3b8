from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

import tactile_zoo as tz
from tactile_zoo.encoders.sparsh import (
    SPARSH_BASE_WEIGHTS,
    SPARSH_SMALL_WEIGHTS,
    SparshEncoder,
    sparsh_sincos_table,
)
from tactile_zoo.hub import CheckpointFormatError, CheckpointMismatchError
from tactile_zoo.registry import ENCODERS

from ..conftest import GOLDENS_DIR
from ..hf_cache import lay_hf_cache

GOLDEN = GOLDENS_DIR / "sparsh"
TINY = {"img_size": (64, 48), "embed_dim": 32, "depth": 1, "num_heads": 2}


def _golden_overrides() -> dict[str, object]:
    cfg = json.loads((GOLDEN / "config.json").read_text())
    return {k: cfg[k] for k in ("img_size", "embed_dim", "depth", "num_heads")}


def _golden_io() -> dict[str, torch.Tensor]:
    return load_file(str(GOLDEN / "io.safetensors"))


def _check_golden(enc: torch.nn.Module) -> None:
    io = _golden_io()
    with torch.no_grad():
        tokens = enc.eval()(io["input"])
    register, patches = enc.split_tokens(tokens)
    assert tokens.shape == (1, 301, 96)
    assert (register - io["register_token"]).abs().max().item() <= 1e-4
    assert (patches - io["patch_tokens"]).abs().max().item() <= 1e-4


@pytest.mark.parametrize("name", ["sparsh", "sparsh_base", "sparsh_small"])
def test_golden_released_safetensors_reproduced(name: str) -> None:
    enc = tz.create_encoder(name, checkpoint=GOLDEN / "weights.safetensors", **_golden_overrides())
    _check_golden(enc)


def _dino_training_state(released: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The released bare keys as they sit in Sparsh's DINO training module."""
    state = {f"teacher_encoder.backbone.{k}": v for k, v in released.items()}
    state |= {f"student_encoder.backbone.{k}": v + 1 for k, v in released.items()}
    state |= {
        "teacher_encoder.dino_head.last_layer.weight": torch.zeros(8, 4),
        "student_encoder.dino_head.last_layer.weight": torch.zeros(8, 4),
        "dino_loss.center": torch.zeros(1, 8),
    }
    return state


def test_golden_dino_ckpt_layout_reproduced(tmp_path: Path) -> None:
    state = _dino_training_state(load_file(str(GOLDEN / "weights.safetensors")))
    # A tensor-only re-save of the Fabric checkpoint ({"model": ...}) and a Lightning-style one.
    torch.save({"model": state}, tmp_path / "fabric.ckpt")
    torch.save({"state_dict": state}, tmp_path / "lightning.ckpt")
    for name in ("fabric.ckpt", "lightning.ckpt"):
        _check_golden(
            tz.create_encoder("sparsh", checkpoint=tmp_path / name, **_golden_overrides())
        )


class _Scheduler:
    pass


def test_pickled_ckpt_points_to_the_safetensors(tmp_path: Path) -> None:
    state = _dino_training_state(load_file(str(GOLDEN / "weights.safetensors")))
    torch.save({"model": state, "scheduler": _Scheduler()}, tmp_path / "dino_vitbase.ckpt")
    with pytest.raises(
        CheckpointFormatError, match=r"weights_only=True.*dino_vitbase\.safetensors"
    ):
        tz.create_encoder(
            "sparsh", checkpoint=tmp_path / "dino_vitbase.ckpt", **_golden_overrides()
        )


def test_unknown_upstream_keys_fail_the_strict_load(tmp_path: Path) -> None:
    state = _dino_training_state(load_file(str(GOLDEN / "weights.safetensors")))
    state["teacher_encoder.mystery.weight"] = torch.zeros(3)
    torch.save(state, tmp_path / "extra.pth")
    with pytest.raises(CheckpointMismatchError, match=r"unexpected key\(s\): backbone.teacher"):
        tz.create_encoder("sparsh", checkpoint=tmp_path / "extra.pth", **_golden_overrides())


def test_frequency_bands_of_another_width_are_refused(tmp_path: Path) -> None:
    state = load_file(str(GOLDEN / "weights.safetensors"))
    state["pos_embed.frequency_bands"] = torch.ones(2, 25)
    save_file(state, str(tmp_path / "w.safetensors"))
    with pytest.raises(CheckpointFormatError, match=r"\(2, 25\), expected \(2, 24\)"):
        tz.create_encoder("sparsh", checkpoint=tmp_path / "w.safetensors", **_golden_overrides())


def test_sincos_table_matches_the_upstream_formula() -> None:
    dim, grid = 20, (3, 4)  # nb = ceil(20 / 4) = 5
    table = sparsh_sincos_table(grid, dim)
    assert table.shape == (12, 20) and table.dtype == torch.float32
    for n in range(12):
        i, j = divmod(n, 4)  # row-major
        f = [10000.0 ** (-k / 5) for k in range(5)]
        want = (
            [math.sin(i * fk) for fk in f]
            + [math.cos(i * fk) for fk in f]
            + [math.sin(j * fk) for fk in f]
            + [math.cos(j * fk) for fk in f]
        )
        assert torch.allclose(table[n], torch.tensor(want), atol=1e-6)
    # a width not divisible by 4: the last column block is truncated
    assert torch.equal(sparsh_sincos_table(grid, 18), sparsh_sincos_table(grid, 20)[:, :18])


def test_position_embedding_is_fixed_and_skips_the_register_token() -> None:
    enc = tz.create_encoder("sparsh", **TINY)
    assert not any("pos" in k or "sincos" in k for k in enc.state_dict())
    assert not any("pos" in n or "sincos" in n for n, _ in enc.named_parameters())
    vit = enc.backbone
    patches = torch.randn(2, 5, 7, 32)  # NHWC from the dynamic patch embedding
    out = vit._pos_embed(patches)
    assert out.shape == (2, 1 + 35, 32)
    assert torch.equal(out[:, 0], vit.reg_token[:, 0].expand(2, -1))
    expected = patches.reshape(2, 35, 32) + sparsh_sincos_table((5, 7), 32)
    assert torch.allclose(out[:, 1:], expected, atol=1e-6)


@given(batch=st.integers(1, 2), grid=st.tuples(st.integers(1, 5), st.integers(1, 5)))
def test_tokens_at_any_grid_use_that_grids_table(batch: int, grid: tuple[int, int]) -> None:
    enc = _tiny()
    hw = (grid[0] * 16, grid[1] * 16)
    x = torch.rand(batch, 6, *hw)
    with torch.no_grad():
        tokens = enc(x)
        # the same forward spelled out: embed, add the grid's own table, prepend register
        vit = enc.backbone
        emb = vit.patch_embed(x).reshape(batch, -1, 32) + sparsh_sincos_table(grid, 32)
        seq = torch.cat((vit.reg_token.expand(batch, -1, -1), emb), dim=1)
        manual = vit.norm(vit.blocks(seq))
    assert enc.token_grid(hw) == grid
    assert tokens.shape == (batch, 1 + grid[0] * grid[1], 32)
    assert torch.allclose(tokens, manual, atol=1e-5)


_TINY_ENCODER: list[SparshEncoder] = []


def _tiny() -> SparshEncoder:
    if not _TINY_ENCODER:
        _TINY_ENCODER.append(tz.create_encoder("sparsh", **TINY).eval())
    return _TINY_ENCODER[0]


def test_defaults_match_the_released_models() -> None:
    with torch.device("meta"):
        base, small = tz.create_encoder("sparsh_base"), tz.create_encoder("sparsh_small")
        alias = tz.create_encoder("sparsh")
    for enc, dim, heads in ((base, 768, 12), (small, 384, 6), (alias, 768, 12)):
        assert isinstance(enc, SparshEncoder)
        vit = enc.backbone
        assert (enc.embed_dim, len(vit.blocks), vit.blocks[0].attn.num_heads) == (dim, 12, heads)
        assert enc.num_prefix_tokens == 1 and vit.cls_token is None
        assert vit.reg_token.shape == (1, 1, dim) and vit.pos_embed is None
        assert vit.patch_embed.proj.weight.shape == (dim, 6, 16, 16)
        norms = [m for m in enc.modules() if isinstance(m, torch.nn.LayerNorm)]
        assert len(norms) == 25 and all(m.eps == 1e-6 for m in norms)
        assert hasattr(vit.blocks[0].ls1, "gamma") and hasattr(vit.blocks[0].ls2, "gamma")
        assert enc.frozen_in_policy is True
        spec = enc.input_spec
        assert (spec.channels, spec.size, spec.value_range) == (6, (320, 240), (0.0, 1.0))
        assert spec.mean is None and spec.std is None
        assert spec.needs_background is True and spec.frame_stride == 4
        assert spec.portrait is True and spec.crop_aspect == pytest.approx(4 / 3)
        assert spec.resize_shorter is None and spec.color_order == "RGB"
        assert enc.token_grid((320, 240)) == (20, 15)
    # ViT-B/16 with a 6-channel stem and one register token, no CLS and no learned positions
    assert sum(p.numel() for p in base.parameters()) == 86_255_616
    assert sum(p.numel() for p in small.parameters()) == 21_894_144


def test_registration_licence_and_weight_sources() -> None:
    for name in ("sparsh", "sparsh_base", "sparsh_small"):
        assert ENCODERS.get(name).licence == "CC-BY-NC-4.0"
    assert ENCODERS.get("sparsh").weights == SPARSH_BASE_WEIGHTS
    assert SPARSH_BASE_WEIGHTS.repo_id == "facebook/sparsh-dino-base"
    assert SPARSH_BASE_WEIGHTS.files == ("dino_vitbase.safetensors",)
    assert len(SPARSH_BASE_WEIGHTS.revision or "") == 40
    assert SPARSH_SMALL_WEIGHTS.files == ("dino_vitsmall.safetensors",)


def test_overrides() -> None:
    enc = tz.create_encoder("sparsh", frame_stride=5, img_size=(224, 224), embed_dim=128, depth=2)
    assert enc.input_spec.frame_stride == 5 and enc.input_spec.size == (224, 224)
    assert enc.backbone.blocks[0].attn.num_heads == 2  # embed_dim // 64 unless given
    with pytest.raises(ValueError, match="multiples of 16"):
        tz.create_encoder("sparsh", img_size=(100, 240))
    with pytest.raises(ValueError, match="divisible by num_heads"):
        tz.create_encoder("sparsh", embed_dim=96, num_heads=5)


def test_bad_inputs_raise_clear_errors() -> None:
    enc = _tiny()
    with pytest.raises(ValueError, match=r"expected 6 channels.*got \(1, 3, 64, 48\)"):
        enc(torch.rand(1, 3, 64, 48))
    with pytest.raises(ValueError, match=r"multiples of 16, got \(64, 50\)"):
        enc(torch.rand(1, 6, 64, 50))
    with pytest.raises(ValueError, match="4-D image batch"):
        enc(torch.rand(6, 64, 48))
    with pytest.raises(TypeError, match="uint8"):
        enc(torch.zeros(1, 6, 64, 48, dtype=torch.uint8))
    with pytest.raises(ValueError, match="multiples of 16"):
        enc.token_grid((65, 48))


def test_save_pretrained_round_trip(tmp_path: Path) -> None:
    enc = tz.create_encoder("sparsh", **TINY).eval()
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    enc.save_pretrained(tmp_path / "enc")
    x = torch.rand(2, 6, 64, 48)
    loaded = tz.from_pretrained(tmp_path / "enc").eval()
    assert isinstance(loaded, SparshEncoder) and loaded.input_spec == enc.input_spec
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))


def _zero_released(manifest_key: str) -> dict[str, torch.Tensor]:
    manifest = json.loads((GOLDEN / "released_key_manifest.json").read_text())
    return {k: torch.zeros(shape) for k, shape in manifest[manifest_key]}


def _lay_zero_released(cache: Path, manifest_key: str, source: tz.WeightSource) -> Path:
    """Zero-filled full-size weights in the released layout, placed in an offline HF cache."""
    snapshot = lay_hf_cache(
        cache,
        source.repo_id,
        {source.files[0]: b""},
        **({"revision": source.revision} if source.revision else {}),
    )
    path = snapshot / source.files[0]
    save_file(_zero_released(manifest_key), str(path))
    return path


@pytest.mark.parametrize(
    "name, manifest_key, source",
    [
        ("sparsh_base", "vit_base", SPARSH_BASE_WEIGHTS),
        ("sparsh_small", "vit_small", SPARSH_SMALL_WEIGHTS),
    ],
)
def test_full_size_released_layout_loads_strictly_from_the_offline_hub(
    name: str, manifest_key: str, source: tz.WeightSource, hf_offline_cache: Path
) -> None:
    # pretrained=True resolves the file and then runs the same loader as checkpoint=<file>.
    _lay_zero_released(hf_offline_cache, manifest_key, source)
    enc = tz.create_encoder(name, pretrained=True, cache_dir=hf_offline_cache)
    assert not enc.backbone.patch_embed.proj.weight.any()
    assert not enc.backbone.reg_token.any()
    assert not enc.backbone.blocks[11].ls2.gamma.any()


def test_full_size_released_file_loads_strictly_and_names_missing_keys(
    hf_offline_cache: Path,
) -> None:
    path = _lay_zero_released(hf_offline_cache, "vit_small", SPARSH_SMALL_WEIGHTS)
    enc = tz.create_encoder("sparsh_small", checkpoint=path)
    assert not enc.backbone.norm.weight.any()
    state = load_file(str(path))
    del state["blocks.11.ls2.gamma"]
    save_file(state, str(path))
    with pytest.raises(CheckpointMismatchError, match=r"missing key\(s\): backbone.blocks.11.ls2"):
        tz.create_encoder("sparsh_small", checkpoint=path)


@pytest.mark.slow
def test_full_size_forward_on_digit_geometry() -> None:
    enc = tz.create_encoder("sparsh").eval()
    with torch.no_grad():
        tokens = enc(torch.rand(1, 6, 320, 240))
    assert tokens.shape == (1, 301, 768)
    assert torch.isfinite(tokens).all()


def test_digit_frames_through_the_spec_pipeline(
    digit_frames: tuple[np.ndarray, np.ndarray],
) -> None:
    from tactile_zoo.transforms import for_encoder

    frames = digit_frames[0]
    enc = tz.create_encoder("sparsh", embed_dim=32, depth=1, num_heads=2).eval()
    x = for_encoder(enc, color_order="BGR").process_sequence(frames)
    assert x.shape == (len(frames), 6, 320, 240)
    assert float(x.min()) >= 0.0 and float(x.max()) <= 1.0
    with torch.no_grad():
        tokens = enc(x)
    assert tokens.shape == (len(frames), 301, 32)
