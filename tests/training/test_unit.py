"""UniT adaptation: decoder layout and numerics, released-checkpoint loading, a short run, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file

import tactile_zoo as tz
from tactile_zoo.cli import main
from tactile_zoo.data import Episode
from tactile_zoo.encoders.unit import UniTConfig
from tactile_zoo.hub import load_state_dict_strict
from tactile_zoo.training import RunConfig, fit
from tactile_zoo.training.checkpoint import latest_checkpoint, load_checkpoint
from tactile_zoo.training.encoder_task import EncoderPretrainConfig
from tactile_zoo.training.unit import UniTObjective, UniTTask, VQGANDecoder

from ..conftest import GOLDENS_DIR
from .conftest import NUM_BG, TINY_UNIT, fixed_batch_loss, params_equal, tiny_pretrain_config

pytestmark = pytest.mark.usefixtures("one_thread")

DATA = GOLDENS_DIR
UNIT_GOLDEN = DATA / "unit"
TINY = TINY_UNIT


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
        pytest.skip("tests/goldens/unit not present")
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
    objective = UniTObjective(tz.create_encoder("unit", **TINY))
    # "Released" starting point: save this model in the VQModel layout and fine-tune from it.
    vq = {k.removeprefix("encoder."): v for k, v in objective.state_dict().items()}
    vq["loss.logvar"] = torch.zeros(())  # loss.* is dropped by name
    torch.save({"state_dict": vq}, tmp_path / "released.ckpt")
    config = EncoderPretrainConfig(
        encoder_kwargs=TINY, init=str(tmp_path / "released.ckpt"), lr=2e-3,
        num_background_frames=NUM_BG,
    )  # fmt: skip
    task = UniTTask(config, episodes=digit_episodes)
    out = tmp_path / "out"
    run = RunConfig(output_dir=str(out), steps=10, batch_size=4, amp="off", device="cpu")
    result = fit(task, run)
    start = UniTTask(config).build_objective()
    # The exported encoder is the fine-tuned one.
    exported = tz.create_encoder("unit", checkpoint=out / "export", **TINY)
    assert params_equal(exported, task.objective.encoder)
    assert not params_equal(exported, start.encoder)
    assert {"rec", "codebook", "commit", "perplexity"} <= set(result.history[-1])
    # The whole autoencoder (decoder included) is in the training state; its loss went down.
    trained = UniTTask(config).build_objective()
    state = load_checkpoint(latest_checkpoint(out))["task"]["state_dict"]
    load_state_dict_strict(trained, {k.removeprefix("objective."): v for k, v in state.items()})
    assert params_equal(trained, task.objective)
    assert fixed_batch_loss(trained, task) < fixed_batch_loss(start, task)


def test_cli_train_unit(
    digit_episode_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "unit_out"
    config = tiny_pretrain_config("unit", out, data=str(digit_episode_dir), steps=4)
    del config["device"]  # the CLI's default device: CUDA where there is one
    path = tmp_path / "unit.yaml"
    path.write_text(yaml.safe_dump(config))
    assert main(["train", str(path), "--set", "steps=2"]) == 0
    assert "exported to" in capsys.readouterr().out
    encoder = tz.create_encoder("unit", checkpoint=out / "export", **TINY)
    assert encoder.embed_dim == 3
    saved = json.loads((out / "train_config.json").read_text())
    assert saved["task"] == "unit" and saved["run"]["steps"] == 2
    assert saved["config"]["encoder_kwargs"] == TINY
    # Running again: nothing left to train; raising steps resumes.
    assert main(["train", str(path), "--set", "steps=2"]) == 2
    assert "nothing left to train" in capsys.readouterr().err
    assert main(["train", str(path), "--set", "steps=3"]) == 0
    assert "trained steps 3..3" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("encoder=resnet18", "pretrains encoders"),
        ("objective.betta=0.3", "did you mean 'objective.beta'"),
        ("closed_fractoin=0.5", "did you mean 'closed_fraction'"),
    ],
)
def test_cli_train_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, message: str
) -> None:
    path = tmp_path / "unit.json"
    path.write_text(json.dumps(tiny_pretrain_config("unit", tmp_path / "o", data=str(tmp_path))))
    assert main(["train", str(path), "--set", override]) == 2
    assert message in capsys.readouterr().err
