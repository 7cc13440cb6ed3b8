"""The runtime's guarantees, on a toy task and on every real task."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import Dataset

from tactile_zoo.data.samplers import EpochSampler
from tactile_zoo.training import RunConfig, TrainingTask, fit, latest_checkpoint
from tactile_zoo.training.config import split_config
from tactile_zoo.training.registry import BUILTIN_TASKS


@dataclass
class ToyConfig:
    """Linear regression.

    Attributes:
        lr: Learning rate.
        nan_at_step: Return a NaN loss at this (1-based) step.
    """

    lr: float = 0.05
    nan_at_step: int | None = None


class _Points(Dataset):
    def __init__(self) -> None:
        gen = torch.Generator().manual_seed(0)
        self.x = torch.randn(32, 3, generator=gen)
        self.y = self.x @ torch.tensor([1.0, -2.0, 0.5]) + 0.1 * torch.randn(32, generator=gen)

    def __len__(self) -> int:
        return 32

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {"x": self.x[i], "y": self.y[i]}


class ToyTask(TrainingTask):
    name = "toy"
    config_class = ToyConfig
    crash_at_step: int | None = None  # not a setting: a resumed run must not differ in it

    def setup(self, ctx: Any, *, batch_size: int, seed: int) -> None:
        super().setup(ctx, batch_size=batch_size, seed=seed)
        self.linear = torch.nn.Linear(3, 1)
        self.data = _Points()
        self.step = 0

    def dataset(self) -> Dataset:
        return self.data

    def step_sampler(self) -> EpochSampler:
        return EpochSampler(len(self.data), self.batch_size, seed=self.seed)

    def optimizer_defaults(self) -> dict[str, Any]:
        return {"lr": self.config.lr}

    def begin_step(self, step: int) -> None:
        self.step = step + 1

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, Any]]:
        err = self.linear(batch["x"]).squeeze(-1) - batch["y"]
        loss = err.pow(2).mean()
        if self.step == self.config.nan_at_step:
            loss = loss * float("nan")
        return loss, {"mae": err.abs().mean()}

    def after_step(self, step: int) -> None:
        if step == self.crash_at_step:
            raise RuntimeError("simulated crash")

    def export(self, directory: Path) -> None:
        save_file(self.linear.state_dict(), str(directory / "toy.safetensors"))


def _toy(out: Path, task: type[ToyTask] = ToyTask, **overrides: Any) -> Any:
    values = {"output_dir": str(out), "steps": 6, "batch_size": 8, "log_every": 1}
    values |= {"checkpoint_every": 2, "amp": "off", **overrides}
    run, config = split_config(values, ToyConfig)
    return fit(task(config), run)


def _rows(out: Path) -> list[dict[str, float]]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_toy_learns_and_lays_out_the_run_folder(tmp_path: Path) -> None:
    result = _toy(tmp_path / "run")
    assert result.losses[-1] < result.losses[0]
    assert [r["step"] for r in _rows(tmp_path / "run")] == [1, 2, 3, 4, 5, 6]
    assert {"loss", "mae", "grad_norm", "lr", "steps_per_s"} <= set(_rows(tmp_path / "run")[0])
    ckpts = sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("step_*"))
    assert ckpts == ["step_00000004", "step_00000006"], "keep_checkpoints=2"
    assert latest_checkpoint(tmp_path / "run").name == "step_00000006"
    assert (
        tmp_path / "run" / "checkpoints" / "step_00000006" / "model" / "toy.safetensors"
    ).is_file()
    assert (result.export_dir / "toy.safetensors").is_file()
    saved = json.loads((tmp_path / "run" / "train_config.json").read_text())
    assert saved["task"] == "toy" and saved["run"]["steps"] == 6


def test_interrupted_and_resumed_run_has_one_metrics_row_per_step(tmp_path: Path) -> None:
    class Crashing(ToyTask):
        crash_at_step = 3

    with pytest.raises(RuntimeError, match="simulated crash"):
        _toy(tmp_path / "run", task=Crashing)  # steps 1-2 logged and checkpointed, then a crash
    assert latest_checkpoint(tmp_path / "run").name == "step_00000002"
    (tmp_path / "run" / "metrics.jsonl").open("a").write('{"step": 3, "loss": 1.0}\n')
    resumed = _toy(tmp_path / "run")
    assert resumed.start_step == 2
    assert [r["step"] for r in _rows(tmp_path / "run")] == [1, 2, 3, 4, 5, 6]
    assert resumed.losses == _toy(tmp_path / "straight").losses[2:], "exact resume"


def test_cosine_schedule_warms_up_decays_and_resumes_on_its_curve(tmp_path: Path) -> None:
    class Crashing(ToyTask):
        crash_at_step = 3

    over = {"lr_schedule": "cosine", "warmup_steps": 2, "min_lr_ratio": 0.1}
    straight = _toy(tmp_path / "straight", **over)
    lrs = [r["lr"] for r in _rows(tmp_path / "straight")]
    # Warm-up 0.025, 0.05; then a half cosine over the 4 remaining steps from 0.05 to 0.005.
    cosine = [0.005 + 0.045 * 0.5 * (1 + math.cos(math.pi * k / 4)) for k in range(4)]
    assert lrs == pytest.approx([0.025, 0.05, *cosine], rel=1e-6)
    with pytest.raises(RuntimeError, match="simulated crash"):
        _toy(tmp_path / "run", task=Crashing, **over)
    resumed = _toy(tmp_path / "run", **over)
    assert [r["lr"] for r in _rows(tmp_path / "run")] == pytest.approx(lrs, rel=1e-6)
    assert resumed.losses == straight.losses[2:], "the resumed run follows the same curve"
    _toy(tmp_path / "constant")
    assert [r["lr"] for r in _rows(tmp_path / "constant")] == pytest.approx([0.05] * 6)


def test_a_checkpoint_from_before_the_schedules_resumes(tmp_path: Path) -> None:
    from tactile_zoo.constants import TRAINING_STATE_FILE

    class Crashing(ToyTask):
        crash_at_step = 3

    with pytest.raises(RuntimeError, match="simulated crash"):
        _toy(tmp_path / "run", task=Crashing)
    # Such a checkpoint's optimiser groups have no initial rate: the group's rate is it.
    file = latest_checkpoint(tmp_path / "run") / TRAINING_STATE_FILE
    state = torch.load(file, weights_only=True)
    for group in state["optimizer"]["param_groups"]:
        del group["initial_lr"]
    torch.save(state, file)
    resumed = _toy(tmp_path / "run")
    assert [r["lr"] for r in _rows(tmp_path / "run")] == pytest.approx([0.05] * 6)
    assert resumed.losses == _toy(tmp_path / "straight").losses[2:]


@pytest.mark.parametrize(
    ("field", "value"), [("lr_schedule", "linear"), ("min_lr_ratio", 1.5), ("warmup_steps", -1)]
)
def test_schedule_settings_are_checked(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=f"RunConfig.{field}"):
        RunConfig(output_dir="out", **{field: value})


def test_non_finite_loss_stops_naming_the_step(tmp_path: Path) -> None:
    with pytest.raises(FloatingPointError, match="step 3"):
        _toy(tmp_path / "run", nan_at_step=3, log_every=5)


def test_resume_refuses_changed_settings_and_allows_listed_ones(tmp_path: Path) -> None:
    _toy(tmp_path / "run", steps=4)
    with pytest.raises(ValueError, match=r"lr: 0\.05 -> 0\.1"):
        _toy(tmp_path / "run", steps=6, lr=0.1)
    with pytest.raises(ValueError, match=r"batch_size: 8 -> 4"):
        _toy(tmp_path / "run", steps=6, batch_size=4)
    with pytest.raises(ValueError, match="nothing left to train"):
        _toy(tmp_path / "run", steps=4)
    more = _toy(tmp_path / "run", steps=6, log_every=3, checkpoint_every=3)  # allowed changes
    assert more.start_step == 4 and len(more.losses) == 2


def test_gradient_accumulation_equals_the_full_batch(tmp_path: Path) -> None:
    one = _toy(tmp_path / "one", checkpoint_every=0)
    two = _toy(tmp_path / "two", checkpoint_every=0, grad_accum=2)
    assert one.losses == pytest.approx(two.losses, rel=1e-5)
    a = load_file(str(one.export_dir / "toy.safetensors"))
    b = load_file(str(two.export_dir / "toy.safetensors"))
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    with pytest.raises(ValueError, match="divisible"):
        _toy(tmp_path / "bad", grad_accum=3)


def test_bad_run_settings() -> None:
    with pytest.raises(ValueError, match="loggers"):
        RunConfig(output_dir="o", loggers=["tensorbored"])
    with pytest.raises(ValueError, match="amp"):
        RunConfig(output_dir="o", amp="fp8")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="steps"):
        RunConfig(output_dir="o", steps=0)


def test_missing_logger_extra_names_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_tensorboard(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError("No module named 'tensorboard'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    with pytest.raises(ImportError, match=r"tactile-zoo\[tensorboard\]"):
        _toy(tmp_path / "run", loggers=["tensorboard"])


# --------------------------------------------------------------------------- every task

TASKS = tuple(BUILTIN_TASKS)
# A task field per task whose change must refuse a resume.
TASK_FIELD = {
    "act": ("num_background_frames", 5),
    "clip_r": ("embed_dim", 4),
    "clip_t": ("embed_dim", 4),
    "sarl": ("closed_fraction", 0.5),
    "unit": ("closed_fraction", 0.5),
    "sparsh": ("closed_fraction", 0.5),
}


@pytest.fixture(scope="module")
def episode_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from tactile_zoo.data import episode_path, make_synthetic_episodes, write_episode

    from .clip_worker import tiny_episodes
    from .conftest import tiny_pretrain_episodes
    from .test_act import NUM_BG

    root = tmp_path_factory.mktemp("task_episodes")
    make_synthetic_episodes(
        root / "act", 3, length=24, camera_hw=(32, 32), tactile_hw=(64, 48),
        num_blank_frames=NUM_BG, cameras=("wrist",),
    )  # fmt: skip
    for name, episodes in (("clip", tiny_episodes()), ("pretrain", tiny_pretrain_episodes())):
        for i, ep in enumerate(episodes):
            write_episode(episode_path(root / name, i), ep)
    return {"act": root / "act", "clip": root / "clip", "pretrain": root / "pretrain"}


def _task_config(task: str, out: Path, dirs: dict[str, Path], **overrides: Any) -> dict[str, Any]:
    """A tiny flat config of ``task`` (what a config file holds), 4 steps, checkpoint at 2."""
    from .clip_worker import tiny_config
    from .conftest import tiny_pretrain_config
    from .test_act import _values

    common = {"steps": 4, "checkpoint_every": 2, "log_every": 1, **overrides}
    if task == "act":
        return {"task": "act", **_values(dirs["act"], out, **common)}
    if task.startswith("clip"):
        return tiny_config(str(out), task=task, data=str(dirs["clip"]), min_stride=5, **common)
    return tiny_pretrain_config(task, out, data=str(dirs["pretrain"]), **common)


def _safetensors(folder: Path) -> dict[str, dict[str, torch.Tensor]]:
    return {str(p.relative_to(folder)): load_file(str(p)) for p in folder.rglob("*.safetensors")}


@pytest.mark.parametrize("task", TASKS)
def test_every_task_resumes_exactly_and_refuses_changed_settings(
    task: str, episode_dirs: dict[str, Path], tmp_path: Path
) -> None:
    from tactile_zoo.cli import train_from_config

    def run(out: str, **overrides: Any) -> Any:
        return train_from_config(_task_config(task, tmp_path / out, episode_dirs, **overrides))

    straight = run("a")
    assert run("b", steps=2).losses == straight.losses[:2]
    (tmp_path / "b" / "metrics.jsonl").open("a").write('{"step": 3, "loss": 0.0}\n')  # a lost step
    resumed = run("b")  # the same config on the same folder resumes
    assert resumed.start_step == 2
    assert resumed.losses == straight.losses[2:], "the loss sequence of an uninterrupted run"
    assert [r["step"] for r in _rows(tmp_path / "b")] == [1, 2, 3, 4], "one metrics row per step"
    a, b = _safetensors(straight.export_dir), _safetensors(resumed.export_dir)
    assert a and a.keys() == b.keys()
    assert all(torch.equal(a[f][k], b[f][k]) for f in a for k in a[f]), "same exported weights"

    with pytest.raises(ValueError, match="seed: 0 -> 1"):
        run("b", steps=6, seed=1)
    field, value = TASK_FIELD[task]
    with pytest.raises(ValueError, match=f"{field}: "):
        run("b", steps=6, **{field: value})
