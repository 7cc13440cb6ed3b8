from __future__ import annotations

import json

import pytest

from tactile_zoo.cli import main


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
