"""``tactile-zoo pretrain`` on a folder of HDF5 episodes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import tactile_zoo as tz
from tactile_zoo.cli import main

TINY = {"ch": 32, "ch_mult": [1, 2], "num_res_blocks": 1, "attn_resolutions": [16], "resolution": 32,
        "n_embed": 16, "img_size": [32, 24]}  # fmt: skip


def test_cli_pretrain_unit(
    digit_episode_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "unit_out"
    argv = ["pretrain", "--encoder", "unit", "--data", str(digit_episode_dir), "--out", str(out),
            "--steps", "2", "--batch-size", "2", "--encoder-args", json.dumps(TINY),
            "--num-background-frames", "4"]  # fmt: skip
    assert main(argv) == 0
    assert "encoder saved to" in capsys.readouterr().out
    encoder = tz.create_encoder("unit", checkpoint=out, **TINY)
    assert encoder.embed_dim == 3
    assert json.loads((out / "pretrain.json").read_text())["config"]["steps"] == 2
    # Running again resumes at the end: nothing left to do.
    assert main(argv) == 0
    assert "already trained" in capsys.readouterr().out


def test_cli_pretrain_errors(
    digit_episode_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["pretrain", "--data", str(digit_episode_dir), "--out", str(tmp_path / "o")]
    assert main([*base, "--encoder", "unit", "--encoder-args", "[1, 2]"]) == 2
    assert "JSON object" in capsys.readouterr().err
    assert main([*base, "--encoder", "resnet18"]) == 2
    assert "no pretraining objective" in capsys.readouterr().err
