"""The soak benchmark's short version runs clean: episodes readable, nothing lost unflagged."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "soak_rollout.py"


def test_a_five_second_soak_passes_its_goals(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_thread: None
) -> None:
    spec = importlib.util.spec_from_file_location("soak_rollout", SCRIPT)
    assert spec is not None and spec.loader is not None
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    out = tmp_path / "report.json"
    rc = soak.main(
        [
            "--seconds",
            "5",
            "--size",
            "small",
            "--episode-steps",
            "30",
            "--root",
            str(tmp_path / "eps"),
        ]
        + ["--json", str(out)]
    )
    report = json.loads(out.read_text())
    assert rc == 0, report["problems"]
    rec = report["recording"]
    assert rec["episodes"] >= 1 and rec["written"] + rec["dropped"] == rec["steps"] >= 30
    assert rec["max_age_s"] < 0.1  # 30 and 60 Hz grids: at most a period old
    assert report["policy"]["rollouts"] >= 1 and report["policy"]["steps"] >= 1
    # The episodes were checked and deleted (no --keep); the report went to stdout too.
    assert list((tmp_path / "eps").glob("*.hdf5")) == []
    assert json.loads(capsys.readouterr().out)["ok"] is True
