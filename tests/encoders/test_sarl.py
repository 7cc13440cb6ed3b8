from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

import tactile_zoo as tz
from tactile_zoo.encoders.sarl import SARLEncoder
from tactile_zoo.hub import CheckpointMismatchError

TINY = {"img_size": (64, 64)}


def _trained(enc: nn.Module) -> nn.Module:
    """Perturb weights and run BatchNorm in train mode so running stats differ from init."""
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        enc.train()
        enc(torch.rand(4, 3, 64, 64))
    return enc.eval()


def _upstream_lightning_state(enc: SARLEncoder) -> dict[str, torch.Tensor]:
    """The encoder as upstream SARL's LightningModule stores it, with all training-only parts."""
    state = {
        f"online_encoder.{k.removeprefix('backbone.')}": v.clone()
        for k, v in enc.state_dict().items()
    }
    state.update({f"target_encoder.{k[len('online_encoder.') :]}": v + 1 for k, v in state.items()})
    state.update(
        {
            "online_head.projector.0.weight": torch.randn(2048, 512),
            "online_head.predictor.3.bias": torch.randn(256),
            "target_projector.0.weight": torch.randn(2048, 512),
            "ppda.prototypes": torch.randn(32, 256),
        }
    )
    return state


def test_online_encoder_checkpoint_round_trip(tmp_path: Path) -> None:
    enc = _trained(tz.create_encoder("sarl", **TINY))
    ckpt = tmp_path / "sarl.ckpt"
    torch.save({"state_dict": _upstream_lightning_state(enc), "epoch": 99}, ckpt)
    loaded = tz.create_encoder("sarl", checkpoint=ckpt, **TINY).eval()
    for key, value in enc.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))


def test_unknown_keys_in_an_upstream_checkpoint_fail_strictly(tmp_path: Path) -> None:
    enc = tz.create_encoder("sarl", **TINY)
    state = _upstream_lightning_state(enc)
    state["online_encoder.fc.weight"] = torch.zeros(10, 512)
    state["sal.weight"] = torch.zeros(1)
    torch.save({"state_dict": state}, tmp_path / "bad.ckpt")
    with pytest.raises(CheckpointMismatchError, match=r"backbone\.fc\.weight.*sal\.weight"):
        tz.create_encoder("sarl", checkpoint=tmp_path / "bad.ckpt", **TINY)
    state = _upstream_lightning_state(enc)
    state.pop("online_encoder.layer4.1.bn2.running_var")
    torch.save({"state_dict": state}, tmp_path / "missing.ckpt")
    with pytest.raises(CheckpointMismatchError, match="missing"):
        tz.create_encoder("sarl", checkpoint=tmp_path / "missing.ckpt", **TINY)


def test_plain_resnet_keys_load_too(tmp_path: Path) -> None:
    enc = _trained(tz.create_encoder("sarl", **TINY))
    bare = {k.removeprefix("backbone."): v for k, v in enc.state_dict().items()}
    bare["fc.weight"] = torch.zeros(1000, 512)
    bare["fc.bias"] = torch.zeros(1000)
    torch.save(bare, tmp_path / "resnet.pth")
    loaded = tz.create_encoder("sarl", checkpoint=tmp_path / "resnet.pth", **TINY).eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))


def test_spec_tokens_and_trainable_batchnorm() -> None:
    enc = tz.create_encoder("sarl")
    spec = enc.input_spec
    assert spec.size == (224, 224) and spec.mean == spec.std == (0.5, 0.5, 0.5)
    assert spec.value_range == (0.0, 1.0) and spec.needs_background
    assert enc.frozen_in_policy and enc.embed_dim == 512
    assert type(enc.backbone.bn1) is nn.BatchNorm2d
    assert "backbone.bn1.num_batches_tracked" in enc.state_dict()
    with torch.no_grad():
        tokens = enc.eval()(torch.rand(2, 3, 224, 224))
    assert tokens.shape == (2, 49, 512)
    assert enc.token_grid((224, 224)) == (7, 7)


def test_pretrained_true_says_to_pretrain() -> None:
    with pytest.raises(ValueError, match=r"no released weights.*pretrain.*checkpoint="):
        tz.create_encoder("sarl", pretrained=True, **TINY)


def test_save_pretrained_round_trip(tmp_path: Path) -> None:
    enc = _trained(tz.create_encoder("sarl", **TINY))
    enc.save_pretrained(tmp_path / "sarl")
    loaded = SARLEncoder.from_pretrained(tmp_path / "sarl").eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(loaded(x), enc(x))
