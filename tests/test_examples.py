"""The documented examples run and do what their pages say."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bc_policy_example_trains_saves_and_reloads(tmp_path: Path, one_thread: None) -> None:
    result = _load("bc_policy").main(tmp_path, steps=8)
    assert result["last_loss"] < result["first_loss"]
    assert result["reload_max_abs_difference"] == pytest.approx(0.0, abs=1e-6)
    assert result["encoder_reload_max_abs_difference"] == pytest.approx(0.0, abs=1e-6)
    assert result["fusion_is_film"] == 1.0


def test_record_and_run_example_records_then_runs_within_the_limits(
    tmp_path: Path, one_thread: None
) -> None:
    result = _load("record_and_run").main(tmp_path, steps=12)
    assert result["recorded_steps"] == 24 and result["policy_steps"] == 12
    assert result["held"] == 0.0
    assert result["max_target_change"] <= 0.05 + 1e-12  # fake_spec's max_step
