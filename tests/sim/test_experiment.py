"""The touch experiment's short version: demos, two trainings, closed-loop evaluation and the
stage table, at tiny sizes. It asserts only that the pipeline completes and writes its table
(the full-size numbers are a benchmark, docs/sim.md)."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks import sim_experiment

from tactile_zoo.sim.tasks import STAGES


def test_the_experiment_completes_and_writes_its_stage_table(tmp_path: Path, one_thread) -> None:
    out, plot = tmp_path / "experiment.json", tmp_path / "experiment.svg"
    args = ["--task", "TouchSqueeze", "--demos", "3", "--steps", "2", "--batch", "2"]
    args += ["--episodes", "1", "--camera-hw", "24", "32", "--tactile-hw", "32", "24"]
    args += ["--models", "vision_only", "resnet18_concat", "--work", str(tmp_path / "work")]
    assert sim_experiment.main([*args, "--out", str(out), "--plot", str(plot)]) == 0
    report = json.loads(out.read_text())
    assert report["demos"]["expert_successes"] == 3
    assert set(report["models"]) == {"vision_only", "resnet18_concat"}
    for entry in report["models"].values():
        assert list(entry["eval"]["stages"]) == list(STAGES)
        assert len(entry["eval"]["per_episode"]) == 1
        assert Path(entry["export"], "config.json").is_file()
    assert plot.read_text().startswith("<svg")


def test_expert_options_reach_the_demos_expert(tmp_path: Path, monkeypatch) -> None:
    from tactile_zoo.sim import experts

    made = []

    def spy(station, **options):
        made.append(options)
        return experts.WipeExpert(station, **options)

    monkeypatch.setattr(experts, "make_expert", spy)
    args = sim_experiment.make_parser().parse_args(
        ["--task", "Wipe", "--demos", "1", "--camera-hw", "24", "32"]
        + ["--expert-option", "rows=-0.008,0,0.008", "--work", str(tmp_path)]
    )
    assert sim_experiment.record_demos(args, tmp_path / "demos")["expert_successes"] == 1
    assert made == [{"rows": (-0.008, 0.0, 0.008)}]
