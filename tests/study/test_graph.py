"""The study config and its job graph: expansion, shared jobs, the paper's settings, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from tactile_zoo.cli import main
from tactile_zoo.config_files import ConfigError
from tactile_zoo.study import build_graph, load_study
from tactile_zoo.study.config import study_from_mapping

from .tiny import tiny_study

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "tactic"


def _write(tmp_path: Path, values: dict[str, object]) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(values))
    return path


def test_dry_run_lists_the_shared_pretraining_once(tmp_path: Path, capsys) -> None:
    config = _write(tmp_path, tiny_study("out"))
    assert main(["study", str(config), "--dry-run"]) == 0
    out = capsys.readouterr().out
    lines = [line.split()[0] for line in out.splitlines()[1:]]
    assert lines.count("pretrain/PressHold/sarl") == 1
    assert lines.count("record/PressHold") == 1
    # 2 encoders x 2 fusions + vision-only: 5 ACT jobs and 5 evaluations; CLIP-R per encoder.
    assert sum(x.startswith("act/") for x in lines) == 5
    assert sum(x.startswith("eval/") for x in lines) == 5
    assert sorted(x for x in lines if x.startswith("clip_r/")) == [
        "clip_r/PressHold/resnet18",
        "clip_r/PressHold/sarl",
    ]
    assert "5 condition(s), 14 job(s)" in out
    pretrain = next(line for line in out.splitlines() if "pretrain/PressHold/sarl " in line)
    assert "used by 2 condition(s)" in pretrain and "needs record/PressHold" in pretrain
    assert not (tmp_path / "out").exists()  # a dry run writes nothing


def test_job_chains_wire_each_export_into_the_next_job(tmp_path: Path) -> None:
    graph = build_graph(study_from_mapping(tiny_study(tmp_path / "s")))
    jobs = graph.jobs
    pre = tmp_path / "s" / "pretrain" / "PressHold" / "sarl" / "export"
    clip = tmp_path / "s" / "clip" / "PressHold" / "sarl" / "clip_r" / "export"
    assert jobs["clip_r/PressHold/sarl"].params["tactile_checkpoint"] == str(pre)
    assert jobs["clip_r/PressHold/sarl"].deps == ("pretrain/PressHold/sarl",)
    act = jobs["act/PressHold/sarl-clip_r/s0"].params
    assert act["tactile_checkpoint"] == str(clip / "tactile_encoder")
    assert act["observation"]["fusion_kwargs"]["checkpoint"] == str(clip / "fusion")
    assert act["observation"]["fusion"] == "clip_r"
    # The CLIP projection is built at the policy's width, with its camera CNN.
    assert jobs["clip_r/PressHold/sarl"].params["observation"]["dim"] == 32
    assert jobs["clip_r/PressHold/sarl"].params["observation"]["vision_backbone"] == "resnet10t"
    assert jobs["act/PressHold/sarl-concat/s0"].params["tactile_checkpoint"] == str(pre)
    assert "tactile_checkpoint" not in jobs["act/PressHold/resnet18-concat/s0"].params
    vision = jobs["act/PressHold/vision_only/s0"].params
    assert vision["observation"]["encoder"] is None
    assert vision["dataset"] == str(tmp_path / "s" / "data" / "PressHold")
    assert jobs["eval/PressHold/vision_only/s0"].deps == ("act/PressHold/vision_only/s0",)
    order = list(jobs)
    for job in jobs.values():
        assert all(order.index(d) < order.index(job.id) for d in job.deps)


def test_only_selects_conditions_with_the_jobs_they_need(tmp_path: Path) -> None:
    graph = build_graph(study_from_mapping(tiny_study(tmp_path / "s")))
    ids = [j.id for j in graph.select("PressHold/sarl-clip_r/*")]
    assert ids == [
        "record/PressHold",
        "pretrain/PressHold/sarl",
        "clip_r/PressHold/sarl",
        "act/PressHold/sarl-clip_r/s0",
        "eval/PressHold/sarl-clip_r/s0",
    ]
    with pytest.raises(ConfigError, match="matches no condition"):
        graph.select("Wipe/*")


def test_paper_config_is_the_papers_grid() -> None:
    graph = build_graph(load_study(CONFIGS / "paper.yaml"))
    assert len(graph.conditions) == 4 * (5 * 5 + 1)
    kinds: dict[str, int] = {}
    for job in graph.jobs.values():
        kinds[job.id.split("/")[0]] = kinds.get(job.id.split("/")[0], 0) + 1
    # Pretraining of SARL, UniT and Sparsh once per task; CLIP-R / CLIP-T per encoder and task.
    assert kinds == {"act": 104, "pretrain": 12, "clip_r": 20, "clip_t": 20}
    for job in graph.jobs.values():
        if job.id.startswith("act/"):
            policy = job.params["policy"]
            assert policy["chunk_size"] == 120 and policy["action_mode"] == "delta"
            coeff = 0.1 if job.id.startswith("act/usbc/") else 0.01
            assert policy["temporal_ensemble_coeff"] == coeff, job.id
    t3 = graph.jobs["act/screw/t3-film/s0"].params
    assert t3["tactile_pretrained"] is True and t3["observation"]["encoder"] == "t3_medium"
    assert graph.jobs["pretrain/vase/unit"].params["init"].endswith("weights/unit_vqgan.ckpt")


def test_sim_small_config_records_and_evaluates_its_tasks() -> None:
    graph = build_graph(load_study(CONFIGS / "sim_small.yaml"))
    assert {c.task for c in graph.conditions} == {"PressHold", "TouchSqueeze"}
    assert all(c.eval_job is not None for c in graph.conditions)
    assert graph.jobs["record/TouchSqueeze"].params["episodes"] == 20


def test_gallery_config_has_every_condition_the_gallery_draws() -> None:
    # docs/study.md's gallery: a stage chart, the encoder x fusion heatmap (two encoders, a
    # plain and both CLIP fusions), PR for both CLIP variants, and a sampler-sized record
    # (the CLIP samplers need a batch of distinct episodes).
    study = load_study(CONFIGS / "sim_gallery.yaml")
    graph = build_graph(study)
    assert {c.name for c in graph.conditions} == {
        "vision_only",
        *(f"{e}-{f}" for e in ("resnet18", "sarl") for f in ("concat", "clip_r", "clip_t")),
    }
    assert all(c.eval_job is not None for c in graph.conditions)
    episodes = graph.jobs["record/TouchSqueeze"].params["episodes"]
    assert study.clip["batch_size"] <= episodes - study.act["val_episodes"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"act": {"policy": {"chunk_szie": 8}}}, "did you mean 'policy.chunk_size'"),
        ({"encoderz": []}, "did you mean 'encoders'"),
        ({"act": {"output_dir": "x"}}, "act.output_dir: set by the study"),
        ({"fusions": ["concatt"]}, r"fusions\[0\]: expected one of"),
        ({"tasks": [{"name": "a", "sim": "NoSuchTask"}]}, "sim: expected one of"),
        ({"tasks": [{"name": "a"}]}, "set exactly one of episodes"),
        ({"tasks": [{"name": "a/b", "episodes": "d"}]}, "tasks.0.name|name: expected letters"),
    ],
)
def test_bad_study_configs_are_refused_naming_the_field(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    values = tiny_study(tmp_path / "s")
    for key, value in change.items():
        if key == "act":
            values["act"] = {**values["act"], **value}  # type: ignore[dict-item]
        else:
            values[key] = value
    with pytest.raises(ConfigError, match=message):
        build_graph(study_from_mapping(values))


def test_relative_paths_are_relative_to_the_study_file(tmp_path: Path) -> None:
    values = tiny_study("runs/s")
    values["tasks"] = [{"name": "real", "episodes": "data/real"}]
    config = load_study(_write(tmp_path, values))
    graph = build_graph(config)
    assert graph.study_dir == tmp_path / "runs" / "s"
    assert graph.jobs["act/real/vision_only/s0"].params["dataset"] == str(tmp_path / "data/real")
    # A real-robot task has no simulated evaluation: its policies are rolled out by operators.
    assert all(c.eval_job is None for c in graph.conditions)
