from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from tactile_zoo.cli import main, make_parser
from tactile_zoo.data import episode_path, write_episode
from tactile_zoo.training.checkpoint import latest_checkpoint
from tactile_zoo.training.config import resolve_config_paths


def test_list_shows_components_params_and_licences(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "resnet18" in out and "concat" in out
    assert "11.17M" in out and "BSD-3-Clause" in out


def test_info_prints_config_spec_and_weights(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "resnet18"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["input_spec"]["size"] == [224, 224]
    assert info["released_weights"]["repo_id"] == "timm/resnet18.tv_in1k"
    assert info["licence"] == "BSD-3-Clause"


def test_unknown_name_is_an_error_with_suggestions(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "resnet19"]) == 2
    assert "Did you mean: resnet18" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_prints_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    # The full demo (all full-size encoders, a minute of ACT training) is `make demo`; here the
    # same code path runs on the cheapest encoder and a short ACT run.
    assert main(["demo", "--encoders", "res*", "--fusions", "concat", "--act-steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "ms/step" in out and "resnet18" in out and "concat" in out
    assert "closed loop with temporal ensembling" in out


def test_the_description_lists_every_command() -> None:
    parser = make_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    assert {"list", "info", "demo", "train", "check-data"} <= set(commands)
    for name in commands:
        assert name in parser.description, name


def test_list_fits_100_columns(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert any("timm/resnet18.tv_in1k@" in line for line in lines)


@pytest.mark.parametrize("argv", [["-v", "list"], ["list", "-v"], ["list", "--verbose"]])
def test_verbose_works_before_and_after_the_command(argv: list[str]) -> None:
    assert make_parser().parse_args(argv).verbose is True
    assert make_parser().parse_args(["list"]).verbose is False


def _sarl_config(tmp_path: Path, **overrides: object) -> Path:
    """A tiny SARL config in ``tmp_path/configs`` reading ``../data`` and writing ``out``."""
    from tests.training.conftest import tiny_pretrain_config, tiny_pretrain_episodes

    data = tmp_path / "data"
    for i, ep in enumerate(tiny_pretrain_episodes()):
        write_episode(episode_path(data, i), ep)
    config = tmp_path / "configs" / "sarl.yaml"
    config.parent.mkdir()
    config.write_text(
        yaml.safe_dump(tiny_pretrain_config("sarl", "out", data="../data", **overrides))
    )
    return config


def test_relative_paths_in_a_config_are_relative_to_its_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    config = _sarl_config(tmp_path, steps=1)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["train", str(config)]) == 0, capsys.readouterr().err
    assert (tmp_path / "configs" / "out" / "export" / "model.safetensors").is_file()
    assert not (elsewhere / "out").exists()


def test_resolve_config_paths() -> None:
    values = {
        "output_dir": "runs/a",
        "data": ["d1", "/abs/d2"],
        "resume": True,
        "tactile_checkpoint": None,
        "fusion_kwargs": {"checkpoint": "f"},
        "steps": 3,
    }
    out = resolve_config_paths(values, "cfg/run.yaml")
    assert out["output_dir"] == str(Path("cfg/runs/a")) and out["data"] == ["cfg/d1", "/abs/d2"]
    assert out["resume"] is True and out["tactile_checkpoint"] is None and out["steps"] == 3
    assert out["fusion_kwargs"] == {"checkpoint": "cfg/f"}
    assert resolve_config_paths({"resume": "ckpt"}, "cfg/run.yaml")["resume"] == "cfg/ckpt"
    # A config in the working directory reads exactly as before.
    assert resolve_config_paths(values, "run.yaml")["output_dir"] == "runs/a"


def test_ctrl_c_prints_the_resume_command_and_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from tactile_zoo.training.sarl import SARLTask

    config = _sarl_config(tmp_path, steps=3)
    forward, calls = SARLTask.forward, []

    def interrupted_at_step_2(self, batch):  # type: ignore[no-untyped-def]
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return forward(self, batch)

    monkeypatch.setattr(SARLTask, "forward", interrupted_at_step_2)
    assert main(["train", str(config), "--set", "log_every=1"]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err
    latest = latest_checkpoint(tmp_path / "configs" / "out")
    assert latest is not None and latest.name == "step_00000001"
    assert f"latest checkpoint: {latest}" in err
    assert f"tactile-zoo train {config} --set log_every=1" in err
    # The printed command resumes.
    monkeypatch.setattr(SARLTask, "forward", forward)
    assert main(["train", str(config), "--set", "log_every=1"]) == 0
    assert "trained steps 2..3" in capsys.readouterr().out
