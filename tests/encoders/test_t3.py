from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import tactile_zoo as tz
from tactile_zoo.encoders.t3 import DIGIT_MEAN, DIGIT_STD, T3_MEDIUM_WEIGHTS, T3Encoder
from tactile_zoo.hub import CheckpointFormatError, CheckpointMismatchError
from tactile_zoo.registry import ENCODERS

from ..conftest import GOLDENS_DIR
from ..hf_cache import lay_hf_cache

GOLDEN = GOLDENS_DIR / "t3"
TINY = {"embed_dim": 32, "num_heads": 2, "encoder_depth": 1, "trunk_depth": 1}


def _golden_overrides() -> dict[str, object]:
    cfg = json.loads((GOLDEN / "config.json").read_text())
    return {k: cfg[k] for k in ("embed_dim", "num_heads", "encoder_depth", "trunk_depth")}


@pytest.mark.parametrize("name", ["t3", "t3_medium"])
def test_golden_released_folder_reproduced(name: str) -> None:
    io = load_file(str(GOLDEN / "io.safetensors"))
    enc = tz.create_encoder(name, checkpoint=GOLDEN, **_golden_overrides()).eval()
    with torch.no_grad():
        tokens = enc(io["input"])
    assert tokens.shape == (1, 197, 96)
    assert (tokens - io["tokens"]).abs().max().item() <= 1e-4


def test_layernorm_eps_differs_between_encoder_and_trunk() -> None:
    with torch.device("meta"):
        enc = tz.create_encoder("t3_medium")
    blocks = enc.backbone.blocks
    assert [b.norm1.eps for b in blocks] == [1e-6] * 3 + [1e-5] * 9
    assert [b.norm2.eps for b in blocks] == [1e-6] * 3 + [1e-5] * 9
    assert enc.backbone.norm.eps == 1e-5


def test_encoder_and_trunk_map_onto_one_block_sequence() -> None:
    enc = tz.create_encoder("t3_medium", **_golden_overrides())
    encoder = torch.load(GOLDEN / "encoders" / "digit.pth", weights_only=True)
    trunk = torch.load(GOLDEN / "trunk.pth", weights_only=True)
    merged = enc.merge_released(encoder, trunk)
    assert set(merged) == set(enc.state_dict())
    assert torch.equal(
        merged["backbone.blocks.0.attn.qkv.weight"], encoder["blocks.0.attn.qkv.weight"]
    )
    assert torch.equal(
        merged["backbone.blocks.1.attn.qkv.weight"], trunk["blocks.0.attn.qkv.weight"]
    )
    assert torch.equal(merged["backbone.blocks.2.mlp.fc2.bias"], trunk["blocks.1.mlp.fc2.bias"])
    assert torch.equal(merged["backbone.norm.weight"], trunk["norm.weight"])


def test_defaults_match_t3_medium() -> None:
    with torch.device("meta"):
        enc, alias = tz.create_encoder("t3_medium"), tz.create_encoder("t3")
    for e in (enc, alias):
        assert isinstance(e, T3Encoder)
        assert (e.embed_dim, len(e.backbone.blocks)) == (768, 12)
        assert e.backbone.blocks[0].attn.num_heads == 12
        assert e.num_prefix_tokens == 1 and e.frozen_in_policy is True
        assert e.backbone.pos_embed.shape == (1, 197, 768)
        spec = e.input_spec
        assert (spec.channels, spec.size, spec.resize_shorter) == (3, (224, 224), 256)
        assert spec.mean == DIGIT_MEAN and spec.std == DIGIT_STD
        assert spec.needs_background is False and spec.frame_stride is None
        assert spec.portrait is False and spec.crop_aspect is None
        assert spec.value_range == (0.0, 1.0) and spec.color_order == "RGB"
        assert e.token_grid((224, 224)) == (14, 14)
    # ViT-B/16 with CLS and learned positions, no classifier head
    assert sum(p.numel() for p in enc.parameters()) == 85_798_656


def test_registration_licence_and_weight_source() -> None:
    for name in ("t3", "t3_medium"):
        entry = ENCODERS.get(name)
        assert entry.licence == "MIT" and entry.weights == T3_MEDIUM_WEIGHTS
    src = T3_MEDIUM_WEIGHTS
    assert (src.repo_id, src.repo_type, src.entry) == (
        "alanz-mit/FoundationTactile",
        "dataset",
        "models/t3_medium",
    )
    assert src.files == ("models/t3_medium/encoders/digit.pth", "models/t3_medium/trunk.pth")


def _copy_golden(tmp_path: Path) -> Path:
    folder = tmp_path / "t3_tiny_layout"
    shutil.copytree(GOLDEN, folder)
    return folder


def test_never_falls_back_to_another_sensors_encoder(tmp_path: Path) -> None:
    folder = _copy_golden(tmp_path)
    (folder / "encoders" / "digit.pth").rename(folder / "encoders" / "gs_green.pth")
    with pytest.raises(FileNotFoundError, match=r"digit.pth not found.*never.*gs_green.pth"):
        tz.create_encoder("t3", checkpoint=folder, **_golden_overrides())


def test_missing_trunk_and_wrong_layout_are_reported(tmp_path: Path) -> None:
    folder = _copy_golden(tmp_path)
    (folder / "trunk.pth").unlink()
    with pytest.raises(FileNotFoundError, match="trunk.pth not found"):
        tz.create_encoder("t3", checkpoint=folder, **_golden_overrides())
    with pytest.raises(CheckpointFormatError, match="released layout"):
        tz.create_encoder("t3", checkpoint=GOLDEN / "trunk.pth", **_golden_overrides())


def test_depth_mismatch_is_named(tmp_path: Path) -> None:
    overrides = _golden_overrides() | {"encoder_depth": 2, "trunk_depth": 1}
    with pytest.raises(
        CheckpointFormatError, match=r"trunk checkpoint has 2 blocks.*trunk_depth=1"
    ):
        tz.create_encoder("t3", checkpoint=GOLDEN, **overrides)


def test_missing_key_is_named_by_the_strict_load(tmp_path: Path) -> None:
    folder = _copy_golden(tmp_path)
    trunk = torch.load(folder / "trunk.pth", weights_only=True)
    trunk.pop("norm.bias")
    torch.save(trunk, folder / "trunk.pth")
    with pytest.raises(CheckpointMismatchError, match=r"1 missing key\(s\): backbone.norm.bias"):
        tz.create_encoder("t3", checkpoint=folder, **_golden_overrides())


class _NotATensor:
    pass


def test_pickles_with_objects_are_refused(tmp_path: Path) -> None:
    folder = _copy_golden(tmp_path)
    trunk = torch.load(folder / "trunk.pth", weights_only=True)
    torch.save({"state_dict": trunk, "cfg": _NotATensor()}, folder / "trunk.pth")
    with pytest.raises(CheckpointFormatError, match="weights_only=True"):
        tz.create_encoder("t3", checkpoint=folder, **_golden_overrides())


def test_bad_inputs_raise_clear_errors() -> None:
    enc = tz.create_encoder("t3", **TINY).eval()
    with pytest.raises(ValueError, match=r"expected spatial size \(H, W\) = \(224, 224\)"):
        enc(torch.rand(1, 3, 256, 256))
    with pytest.raises(ValueError, match="expected 3 channels"):
        enc(torch.rand(1, 6, 224, 224))
    with pytest.raises(ValueError, match="configured input size"):
        enc.token_grid((240, 320))
    with pytest.raises(ValueError, match="multiple of num_heads"):
        tz.create_encoder("t3", embed_dim=100, num_heads=3)


def test_save_pretrained_round_trip(tmp_path: Path) -> None:
    enc = tz.create_encoder("t3", checkpoint=GOLDEN, **_golden_overrides()).eval()
    enc.save_pretrained(tmp_path / "enc")
    loaded = tz.create_encoder("t3", checkpoint=tmp_path / "enc", **_golden_overrides()).eval()
    x = torch.randn(2, 3, 224, 224)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))
    assert isinstance(tz.from_pretrained(tmp_path / "enc"), T3Encoder)


def _zero_released(folder: Path) -> None:
    manifest = json.loads((GOLDEN / "released_key_manifest.json").read_text())
    for name, keys in manifest.items():
        target = folder / name.removeprefix("t3_medium/")
        target.parent.mkdir(parents=True, exist_ok=True)
        torch.save({k: torch.zeros(shape) for k, shape in keys}, target)


def test_full_size_released_layout_loads_from_folder_and_offline_hub(
    hf_offline_cache: Path,
) -> None:
    src = T3_MEDIUM_WEIGHTS
    snapshot = lay_hf_cache(
        hf_offline_cache,
        src.repo_id,
        {f: b"" for f in src.files},
        revision=src.revision,
        repo_type="dataset",
    )
    assert src.entry is not None
    folder = snapshot / src.entry
    _zero_released(folder)
    for kwargs in ({"checkpoint": folder}, {"pretrained": True, "cache_dir": hf_offline_cache}):
        enc = tz.create_encoder("t3_medium", **kwargs)
        assert not enc.backbone.pos_embed.any()
        assert not enc.backbone.blocks[11].mlp.fc2.weight.any()
        assert not enc.backbone.norm.weight.any()


@pytest.mark.slow
def test_full_size_forward() -> None:
    enc = tz.create_encoder("t3").eval()
    with torch.no_grad():
        tokens = enc(torch.randn(1, 3, 224, 224))
    assert tokens.shape == (1, 197, 768)
    assert torch.isfinite(tokens).all()


def test_digit_frames_through_the_spec_pipeline(
    digit_frames: tuple[np.ndarray, np.ndarray],
) -> None:
    from tactile_zoo.transforms import for_encoder

    frames = digit_frames[0]
    enc = tz.create_encoder("t3", **TINY).eval()
    x = for_encoder(enc, color_order="BGR")(frames)  # raw frames, no background needed
    assert x.shape == (len(frames), 3, 224, 224)
    with torch.no_grad():
        tokens = enc(x)
    assert tokens.shape == (len(frames), 197, 32)
