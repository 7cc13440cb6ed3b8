"""UniT adaptation: decoder layout and numerics, released-checkpoint loading, a short run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import tactile_zoo as tz
from tactile_zoo.data import Episode
from tactile_zoo.encoders.unit import UniTConfig
from tactile_zoo.hub import load_state_dict_strict
from tactile_zoo.pretrain import (
    TactileFrames,
    UniTObjective,
    VQGANDecoder,
)

from .helpers import fixed_batch_loss, params_equal

DATA = Path(__file__).resolve().parents[1] / "data" / "goldens"
UNIT_GOLDEN = DATA / "unit"
TINY = {"ch": 32, "ch_mult": (1, 2), "num_res_blocks": 1, "attn_resolutions": (16,), "resolution": 32,
        "n_embed": 16, "img_size": (32, 24)}  # fmt: skip


def test_decoder_matches_taming_golden() -> None:
    cfg = json.loads((DATA / "vqgan_decoder" / "config.json").read_text())["ddconfig"]
    dec = VQGANDecoder(UniTConfig(**{k: v for k, v in cfg.items() if k != "dropout"}))
    weights = {
        k.removeprefix("decoder."): v
        for k, v in load_file(str(DATA / "vqgan_decoder" / "weights.safetensors")).items()
    }
    load_state_dict_strict(dec, weights)
    io = load_file(str(DATA / "vqgan_decoder" / "io.safetensors"))
    with torch.no_grad():
        out = dec.eval()(io["z"])
    assert out.shape == io["output"].shape
    assert float((out - io["output"]).abs().max()) <= 1e-4


def _unit_golden() -> tuple[dict, dict[str, torch.Tensor]]:
    cfg = json.loads((UNIT_GOLDEN / "config.json").read_text())
    sd = torch.load(UNIT_GOLDEN / "vqgan.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    return cfg, sd


def test_released_layout_loads_strictly(tmp_path: Path) -> None:
    if not UNIT_GOLDEN.is_dir():
        pytest.skip("tests/data/goldens/unit not present")
    cfg, sd = _unit_golden()
    dd = cfg["ddconfig"]
    kwargs = {
        k: dd[k]
        for k in ("ch", "ch_mult", "num_res_blocks", "attn_resolutions", "resolution", "z_channels")
    }
    enc = tz.create_encoder("unit", n_embed=cfg["n_embed"], embed_dim=cfg["embed_dim"], **kwargs)
    objective = UniTObjective(enc)
    own = objective.state_dict()
    mapped = objective.vqgan_checkpoint_filter(sd)
    # Every decoder-side key of the (partial) golden checkpoint exists here with its shape.
    dec_keys = [k for k in mapped if k.startswith(("decoder.", "post_quant_conv."))]
    assert dec_keys and all(tuple(mapped[k].shape) == tuple(own[k].shape) for k in dec_keys)
    # A complete VQModel file (golden encoder + codebook, decoder filled in) loads strictly.
    full = dict(sd)
    for k, v in own.items():
        if k.startswith(("decoder.", "post_quant_conv.")) and k not in full:
            full[k] = torch.randn_like(v)
    torch.save({"state_dict": full}, tmp_path / "full.ckpt")
    objective.load_vqgan_checkpoint(tmp_path / "full.ckpt")
    io = load_file(str(UNIT_GOLDEN / "io.safetensors"))
    with torch.no_grad():
        latent = objective.encoder.eval().forward_map(io["input"])
    assert float((latent - io["latent"]).abs().max()) <= 1e-4


def test_unit_adaptation_decreases_and_loads_back(
    digit_episodes: list[Episode], tmp_path: Path
) -> None:
    torch.manual_seed(0)
    enc = tz.create_encoder("unit", **TINY)
    objective = UniTObjective(enc)
    # "Released" starting point: save this model in the VQModel layout and fine-tune from it.
    vq = {k.removeprefix("encoder."): v for k, v in objective.state_dict().items()}
    vq["loss.logvar"] = torch.zeros(())  # loss.* is dropped by name
    torch.save({"state_dict": vq}, tmp_path / "released.ckpt")
    result = tz.pretrain(
        "unit", digit_episodes, tmp_path / "out", steps=10, batch_size=4, lr=2e-3,
        encoder_kwargs=TINY, init=tmp_path / "released.ckpt", num_background_frames=4,
    )  # fmt: skip
    start = UniTObjective(tz.create_encoder("unit", **TINY))
    start.load_vqgan_checkpoint(tmp_path / "released.ckpt")
    frames = TactileFrames(digit_episodes)
    # The exported encoder is the fine-tuned one.
    exported = tz.create_encoder("unit", checkpoint=tmp_path / "out", **TINY)
    assert params_equal(exported, result.encoder)
    assert not params_equal(exported, start.encoder)
    assert {"rec", "codebook", "commit", "perplexity"} <= set(result.history[-1])
    # The whole autoencoder (decoder included) is in the training state; its loss went down.
    trained = UniTObjective(tz.create_encoder("unit", **TINY))
    state = torch.load(tmp_path / "out" / "train_state" / "last.pt", weights_only=True)
    trained.load_state_dict(state["objective"])
    assert fixed_batch_loss(trained, frames) < fixed_batch_loss(start, frames)
