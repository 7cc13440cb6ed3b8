from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from safetensors.torch import load_file

from tactile_zoo.act import ACTConfig, ACTPolicy
from tactile_zoo.cli import main
from tactile_zoo.data import EpisodeDataset, make_synthetic_episodes
from tactile_zoo.data.samplers import EpochSampler, ShardedBatchSampler, SubsetSampler
from tactile_zoo.observation_config import ObservationConfig
from tactile_zoo.training import FitResult, fit, latest_checkpoint
from tactile_zoo.training.act import ACTTask, ACTTaskConfig
from tactile_zoo.training.config import split_config
from tactile_zoo.training.distributed import DistContext
from tactile_zoo.transforms import for_encoder

NUM_BG = 4
# A tiny ACT (D = 32, one layer everywhere, chunk 4). The camera ResNet-18 is full size: it is
# what tactile_zoo.build always uses for cameras, and it dominates the cost of a step.
TINY_POLICY = {
    "chunk_size": 4,
    "dim_model": 32,
    "n_heads": 2,
    "dim_feedforward": 64,
    "n_encoder_layers": 1,
    "n_vae_encoder_layers": 1,
    "latent_dim": 8,
}
# A one-block Sparsh: frozen in the policy, frames [t, t - 4] stacked, background subtracted.
TINY_SPARSH = {"img_size": [32, 32], "embed_dim": 32, "depth": 1, "num_heads": 2}


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train_episodes")
    make_synthetic_episodes(
        root,
        3,
        length=24,
        camera_hw=(32, 32),
        tactile_hw=(64, 48),
        num_blank_frames=NUM_BG,
        cameras=("wrist",),
    )
    return root


def _values(episodes: Path, out: Path, **overrides: Any) -> dict[str, Any]:
    """A flat training config (runtime + ACT fields), as a config file holds it."""
    values: dict[str, Any] = {
        "dataset": str(episodes),
        "output_dir": str(out),
        "vision_pretrained": False,
        # The tiny Sparsh of these tests is random and frozen: a test, not a policy to deploy.
        "allow_random_frozen": True,
        "policy": dict(TINY_POLICY),
        "steps": 4,
        "batch_size": 2,
        "val_episodes": 1,
        "val_every": 2,
        "val_samples": 4,
        "log_every": 1,
        "checkpoint_every": 2,
        "num_background_frames": NUM_BG,
        "amp": "off",
    }
    values.update(overrides)
    return values


def _train(episodes: Path, out: Path, **overrides: Any) -> FitResult:
    run, config = split_config(_values(episodes, out, **overrides), ACTTaskConfig)
    return fit(ACTTask(config), run)


# --------------------------------------------------------------------------- sampler


def test_step_batches_depend_only_on_seed_and_step() -> None:
    full = ShardedBatchSampler(EpochSampler(10, 4, seed=3), end_step=6)
    batches = list(full)
    assert len(batches) == 6 and all(len(b) == 4 for b in batches)
    # Steps walk through whole epochs: each run of 10 items is a permutation.
    stream = [i for b in batches for i in b]
    assert sorted(stream[:10]) == list(range(10)) and sorted(stream[10:20]) == list(range(10))
    assert stream[:10] != stream[10:20], "every epoch has its own order"
    resumed = ShardedBatchSampler(EpochSampler(10, 4, seed=3), start_step=4, end_step=6)
    assert list(resumed) == batches[4:]
    other = ShardedBatchSampler(EpochSampler(10, 4, seed=4), end_step=6)
    assert list(other) != batches


def test_a_subset_sampler_draws_the_same_epochs_over_its_items() -> None:
    items = [5, 6, 7, 12, 13]
    inner = EpochSampler(len(items), 2, seed=1)
    sub = SubsetSampler(EpochSampler(len(items), 2, seed=1), items)
    assert sub.batch_size == 2
    for step in range(6):
        assert sub.indices(step) == [items[i] for i in inner.indices(step)]
    stream = [i for step in range(5) for i in sub.indices(step)]
    assert sorted(stream[:5]) == items and sorted(stream[5:10]) == items


def test_skipped_start_frames_start_no_window(episodes: Path, tmp_path: Path) -> None:
    # The idle start of a scripted demo is no training sample: each drawn window starts at or
    # after skip_start_frames in its episode, in training and in validation alike.
    skip = 20
    _, config = split_config(
        _values(episodes, tmp_path / "run", skip_start_frames=skip), ACTTaskConfig
    )
    task = ACTTask(config)
    task.setup(DistContext(0, 1, 0, torch.device("cpu")), batch_size=4, seed=0)
    try:
        sampler = task.step_sampler()
        drawn = [i for step in range(8) for i in sampler.indices(step)]
        frames = [task.train_ds.locate(i)[1] for i in drawn]
        assert min(frames) >= skip and len(set(drawn)) == len(task.train_windows) == 2 * (24 - skip)
        assert task.val_windows is not None
        assert all(task.val_ds.locate(int(i))[1] >= skip for i in task.val_windows)
        assert task.val_ds.window_indices(0).tolist() == list(range(len(task.val_ds)))
    finally:
        task.close()
    with pytest.raises(ValueError, match="leaves no frame"):
        task.train_ds.window_indices(24)
    with pytest.raises(ValueError, match="skip_start_frames must be >= 0"):
        split_config(_values(episodes, tmp_path / "r2", skip_start_frames=-1), ACTTaskConfig)


# --------------------------------------------------------------------------- config


def test_config_files_and_unknown_fields(tmp_path: Path) -> None:
    values = {"task": "act", "dataset": "d", "output_dir": "o", "steps": 7}
    values["policy"] = {"chunk_size": 5}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(values))
    (tmp_path / "c.json").write_text(json.dumps(values))
    from tactile_zoo.config_files import apply_overrides, read_mapping_file

    for name in ("c.yaml", "c.json"):
        flat = read_mapping_file(tmp_path / name)
        flat.pop("task")
        run, cfg = split_config(flat, ACTTaskConfig)
        assert run.steps == 7 and cfg.policy.chunk_size == 5
        assert cfg.policy.lr == 1e-5 and cfg.policy.backbone_lr == 1e-5
        assert cfg.policy.weight_decay == 1e-4 and cfg.policy.grad_clip_norm == 10.0
    over = apply_overrides(values, ["steps=9", "policy.chunk_size=3", "observation.encoder=sparsh"])
    assert over["steps"] == 9 and over["policy"] == {"chunk_size": 3}
    assert over["observation"] == {"encoder": "sparsh"} and values["steps"] == 7
    # The nested parts are typed: the config holds an ACTConfig and an ObservationConfig.
    _, typed = split_config({k: v for k, v in over.items() if k != "task"}, ACTTaskConfig)
    assert isinstance(typed.policy, ACTConfig) and typed.policy.chunk_size == 3
    assert isinstance(typed.observation, ObservationConfig)
    assert typed.observation.encoder == "sparsh" and typed.observation.cameras is None
    with pytest.raises(ValueError, match=r"'stepz' \(did you mean 'steps'\?\)"):
        split_config({"stepz": 3, "dataset": "d", "output_dir": "o"}, ACTTaskConfig)
    with pytest.raises(ValueError, match="chunk"):
        ACTTaskConfig(dataset="d", policy={"chunk": 3})
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump({**values, "task": "actt"}))
    assert main(["train", str(tmp_path / "bad.yaml")]) == 2
    with pytest.raises(ValueError, match=r"\.yaml"):
        read_mapping_file((tmp_path / "c.txt", (tmp_path / "c.txt").write_text("x"))[0])


# --------------------------------------------------------------------------- training loop


def test_exact_resume_gives_the_same_loss_sequence(episodes: Path, tmp_path: Path) -> None:
    # Dropout and the CVAE noise are on, so an unrestored RNG would change the losses.
    common = {"observation": {"encoder": "sparsh", "encoder_kwargs": TINY_SPARSH}}
    straight = _train(episodes, tmp_path / "a", **common)
    assert straight.start_step == 0 and len(straight.losses) == 4
    assert sorted(straight.validation) == [2, 4]

    half = _train(episodes, tmp_path / "b", steps=2, **common)
    assert half.losses == straight.losses[:2]
    resumed = _train(episodes, tmp_path / "b", **common)  # same folder: resumes
    assert resumed.start_step == 2
    assert resumed.losses == straight.losses[2:], "same loss sequence after the resume"
    assert resumed.validation == {4: straight.validation[4]}
    a = load_file(str(straight.export_dir / "model.safetensors"))
    b = load_file(str(resumed.export_dir / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    # The run's folder: checkpoints (newest two kept), a latest pointer, metrics, the policy.
    ckpts = sorted(p.name for p in (tmp_path / "b" / "checkpoints").glob("step_*"))
    assert ckpts == ["step_00000002", "step_00000004"]
    assert latest_checkpoint(tmp_path / "b") == tmp_path / "b" / "checkpoints" / "step_00000004"
    records = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").open()]
    assert [r["step"] for r in records] == [1, 2, 3, 4]
    assert {"l1", "kl", "grad_norm", "lr"} <= set(records[0])
    assert [r["step"] for r in records if "val_loss" in r] == [2, 4]
    # Every checkpoint holds the deployable model at its step.
    assert (tmp_path / "b" / "checkpoints" / "step_00000002" / "model" / "config.json").is_file()

    # The saved policy is deployable: it loads alone and acts on dataset batches.
    policy = ACTPolicy.from_pretrained(straight.export_dir).eval()
    assert policy.obs_encoder.tactile_frozen
    ds = EpisodeDataset(
        episodes,
        tactile_transform=for_encoder(
            policy.obs_encoder.tactile_encoder, num_background_frames=NUM_BG
        ),
        chunk_size=4,
    )
    batch = torch.utils.data.default_collate([ds[i] for i in (0, 9)])
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (2, 4, 8) and bool(torch.isfinite(chunk).all())
    # The normalisation came from the training episodes and was saved with the policy.
    assert not torch.allclose(policy.action_std, torch.ones(8))

    # A folder with checkpoints and resume off is refused; changed settings refuse to resume.
    with pytest.raises(ValueError, match="resume: true"):
        _train(episodes, tmp_path / "b", resume=False, **common)
    with pytest.raises(ValueError, match=r"seed: 0 -> 1"):
        _train(episodes, tmp_path / "b", steps=6, seed=1, **common)


def test_cli_train_with_a_tiny_config(
    episodes: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = {"task": "act", **_values(episodes, tmp_path / "cli", steps=3, val_every=0)}
    (tmp_path / "train.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["train", str(tmp_path / "train.yaml"), "--set", "steps=1"]) == 0
    out = capsys.readouterr().out
    assert "trained steps 1..1" in out and "val_loss" in out
    assert (tmp_path / "cli" / "export" / "model.safetensors").is_file()
    assert main(["train", str(tmp_path / "missing.yaml")]) == 2


@pytest.mark.slow
def test_two_process_gloo_step_matches_one_process(
    episodes: Path, tmp_path: Path, free_port: int
) -> None:
    # Deterministic loss (no CVAE noise, no dropout), so one process and two must agree.
    # Chunk 8 over 24-step episodes pads many windows: the ranks hold different numbers of
    # valid action steps, which only a globally normalised L1 gets right.
    policy = {**TINY_POLICY, "chunk_size": 8, "use_vae": False, "dropout": 0.0}
    kwargs = {
        "steps": 3,
        "batch_size": 4,
        "policy": policy,
        "val_episodes": 0,
        "checkpoint_every": 0,
        "observation": {"encoder": "sparsh", "encoder_kwargs": TINY_SPARSH},
    }
    ds = EpisodeDataset(episodes, chunk_size=8)  # val_episodes=0: every episode trains
    ranks = [
        ShardedBatchSampler(EpochSampler(len(ds), 4, seed=0), rank=r, world_size=2, end_step=3)
        for r in range(2)
    ]
    valid_per_rank = [
        [int((~ds[i]["action_is_pad"]).sum()) for i in batch]
        for step in range(3)
        for sampler in ranks
        for batch in sampler.micro_batches(step)
    ]
    assert len({sum(v) for v in valid_per_rank}) > 1, "the test needs unevenly padded shards"

    single = _train(episodes, tmp_path / "one", **kwargs)
    config = {"task": "act", **_values(episodes, tmp_path / "two", **kwargs)}
    (tmp_path / "ddp.json").write_text(json.dumps(config))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=2",
            "--master_addr=127.0.0.1",
            f"--master_port={free_port}",
            "-m",
            "tactile_zoo.cli",
            "train",
            str(tmp_path / "ddp.json"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert proc.stdout.count("trained steps 1..3") == 1, "only rank 0 reports"
    # The loss of step 1 is computed from identical weights: equal only with global weighting.
    records = [json.loads(line) for line in (tmp_path / "two" / "metrics.jsonl").open()]
    ddp_losses = [r["loss"] for r in records if "loss" in r]
    assert ddp_losses == pytest.approx(single.losses, rel=1e-5)
    one = load_file(str(single.export_dir / "model.safetensors"))
    two = load_file(str(tmp_path / "two" / "export" / "model.safetensors"))
    assert one.keys() == two.keys()
    worst = max(float((one[k].double() - two[k].double()).abs().max()) for k in one)
    assert worst <= 1e-6, f"max |params(1 process) - params(2 processes)| = {worst}"


# --------------------------------------------------------------------------- silent traps


def test_a_random_frozen_encoder_is_refused_before_any_step(episodes: Path, tmp_path: Path) -> None:
    common = {
        "observation": {"encoder": "sparsh", "encoder_kwargs": TINY_SPARSH},
        "allow_random_frozen": False,
    }
    with pytest.raises(ValueError, match="frozen in the policy") as info:
        _train(episodes, tmp_path / "random", **common)
    for remedy in (
        "tactile_pretrained: true",
        "tactile_checkpoint: <folder>",
        "task: sarl|unit|sparsh",
        "allow_random_frozen: true",
    ):
        assert remedy in str(info.value)
    assert not (tmp_path / "random" / "checkpoints").exists()
    assert not (tmp_path / "random" / "metrics.jsonl").is_file()

    # With weights (a checkpoint folder of that encoder) the same run trains.
    from tactile_zoo.registry import create_encoder

    folder = create_encoder("sparsh", pretrained=False, **TINY_SPARSH).save_pretrained(
        tmp_path / "sparsh"
    )
    result = _train(
        episodes,
        tmp_path / "loaded",
        steps=1,
        val_every=0,
        checkpoint_every=0,
        tactile_checkpoint=str(folder),
        **common,
    )
    assert len(result.losses) == 1


def test_vision_pretrained_defaults_agree_with_the_study() -> None:
    import inspect

    from tactile_zoo.observation import build
    from tactile_zoo.training.clip import CLIPTaskConfig

    defaults = {
        "build": inspect.signature(build).parameters["vision_pretrained"].default,
        "act": ACTTaskConfig(dataset="d").vision_pretrained,
        "clip": CLIPTaskConfig().vision_pretrained,
    }
    assert defaults == {"build": True, "act": True, "clip": True}
    assert inspect.signature(build).parameters["vision_backbone"].default == "resnet18"
    assert ACTTaskConfig(dataset="d").observation.vision_backbone == "resnet18"


def _delta_config(episodes: Path) -> ACTTaskConfig:
    """A tiny delta-action ACT with a ResNet-18 touch encoder and resnet10t cameras."""
    return ACTTaskConfig(
        dataset=str(episodes),
        observation=ObservationConfig(
            encoder="resnet18", encoder_kwargs={"img_size": [32, 32]}, vision_backbone="resnet10t"
        ),
        vision_pretrained=False,
        num_background_frames=NUM_BG,
        policy={**TINY_POLICY, "action_mode": "delta"},
    )


def test_policy_carries_the_datasets_preprocessing_and_action_mode(episodes: Path) -> None:
    from tactile_zoo.data.hdf5 import list_episodes
    from tactile_zoo.training.act import make_policy

    config = _delta_config(episodes)
    paths = list_episodes(episodes)
    policy, train_ds, val_ds = make_policy(config, paths[:2], paths[2:])
    assert policy.config.action_mode == "delta" and policy.delta_dims == 7
    assert train_ds.action_mode == val_ds.action_mode == "delta"
    assert train_ds.delta_dims == 7
    assert policy.preprocessor.config.num_background_frames == NUM_BG
    assert policy.preprocessor.config.tactile_color_order == "BGR"
    assert policy.obs_encoder.vision_backbone == "resnet10t"


def test_policy_dataset_serves_the_policy_its_training_batches(episodes: Path) -> None:
    from tactile_zoo.data.hdf5 import list_episodes
    from tactile_zoo.training.act import make_policy, policy_dataset

    config = _delta_config(episodes)
    paths = list_episodes(episodes)
    policy, train_ds, _ = make_policy(config, paths[:2])
    # Rebuilt from the policy alone (as after from_pretrained): the same tensors, background
    # frame count and action mode included.
    again = policy_dataset(policy, paths[:2])
    assert again.num_background_frames == NUM_BG and again.action_mode == "delta"
    for index in (0, len(train_ds) // 2, len(train_ds) - 1):
        a, b = train_ds[index], again[index]
        assert a.keys() == b.keys()
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
