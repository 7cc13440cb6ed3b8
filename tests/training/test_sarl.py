"""SARL objective: view geometry, a short real-frame run, loading back, exact resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given
from hypothesis import strategies as st

import tactile_zoo as tz
from tactile_zoo.data import Episode
from tactile_zoo.training import RunConfig, fit
from tactile_zoo.training.checkpoint import seed_everything
from tactile_zoo.training.encoder_task import EncoderPretrainConfig
from tactile_zoo.training.sarl import SARLObjective, SARLTask
from tactile_zoo.training.views import (
    TwoViewAugment,
    ViewAugmentConfig,
    correspondence_grid,
    sample_crop_box,
)

from .conftest import NUM_BG, TINY_SARL, TINY_SARL_OBJECTIVE, fixed_batch_loss, params_equal

pytestmark = pytest.mark.usefixtures("one_thread")


def _config(**overrides: object) -> EncoderPretrainConfig:
    values = {"encoder_kwargs": TINY_SARL, "objective": TINY_SARL_OBJECTIVE,
              "num_background_frames": NUM_BG, **overrides}  # fmt: skip
    return EncoderPretrainConfig(**values)  # type: ignore[arg-type]


def _run(out: Path, steps: int, **overrides: object) -> RunConfig:
    values = {"steps": steps, "batch_size": 4, "amp": "off", "device": "cpu", **overrides}
    return RunConfig(output_dir=str(out), **values)  # type: ignore[arg-type]


@given(h=st.integers(8, 400), w=st.integers(8, 400), seed=st.integers(0, 10_000))
def test_crop_box_inside_frame(h: int, w: int, seed: int) -> None:
    top, left, ch, cw = sample_crop_box(
        h, w, (0.2, 1.0), (3 / 4, 4 / 3), torch.Generator().manual_seed(seed)
    )
    assert top >= 0 and left >= 0 and top + ch <= h and left + cw <= w and ch > 0 and cw > 0


@given(batch=st.integers(1, 3), seed=st.integers(0, 1000))
def test_two_views_shapes_and_metadata(batch: int, seed: int) -> None:
    aug = TwoViewAugment(ViewAugmentConfig(size=32))
    frames = torch.rand(batch, 3, 40, 30)
    x1, x2, m1, m2 = aug(frames, torch.Generator().manual_seed(seed))
    assert x1.shape == x2.shape == (batch, 3, 32, 32)
    for m in (m1, m2):
        assert len(m) == batch
        assert (
            torch.all(m.orig_h == 40) and torch.all(m.orig_w == 30) and torch.all(m.view_size == 32)
        )
        assert torch.all(m.crop_top + m.crop_h <= 40) and torch.all(m.crop_left + m.crop_w <= 30)
        assert set(m.flip.tolist()) <= {0.0, 1.0}
    # Normalised with mean = std = 0.5: values in [-1, 1].
    assert x1.min() >= -1.0 - 1e-5 and x1.max() <= 1.0 + 1e-5
    y1, *_ = aug(frames, torch.Generator().manual_seed(seed))
    assert torch.equal(x1, y1)


def test_correspondence_aligns_view_content() -> None:
    # Photometric steps off: view 2 warped into view 1 through the recorded geometry must show
    # the same pixels as view 1 where they overlap.
    cfg = ViewAugmentConfig(
        size=64, jitter_p=0.0, gray_p=0.0, blur_sigma=(1e-3, 1e-3), mean=(0.0,) * 3, std=(1.0,) * 3
    )
    aug = TwoViewAugment(cfg)
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 160), torch.linspace(0, 1, 120), indexing="ij")
    frame = torch.stack([yy, xx, (yy * 3).sin() * 0.5 + 0.5])[None].repeat(4, 1, 1, 1)
    x1, x2, m1, m2 = aug(frame, torch.Generator().manual_seed(7))
    grid, mask = correspondence_grid(m1, m2, 64, 64)
    warped = F.grid_sample(x2, grid, mode="bilinear", align_corners=False)
    inside = mask.expand_as(x1).bool()
    assert inside.float().mean() > 0.05
    err = (warped - x1).abs()[inside]
    assert float(err.mean()) < 0.02


def test_sarl_decreases_and_loads_back(digit_episodes: list[Episode], tmp_path: Path) -> None:
    task = SARLTask(_config(lr=1e-2), episodes=digit_episodes)
    result = fit(task, _run(tmp_path / "out", 8, checkpoint_every=5))
    seed_everything(0)  # the runtime seeds with RunConfig.seed, then builds the objective
    start = task.build_objective()
    after, before = fixed_batch_loss(task.objective, task), fixed_batch_loss(start, task)
    assert after < before, (before, after)
    assert {"byol", "sal", "ppda", "ram"} <= set(result.history[-1])
    loaded = tz.create_encoder("sarl", checkpoint=tmp_path / "out" / "export", **TINY_SARL)
    encoder = task.objective.encoder
    assert params_equal(loaded, encoder)
    x = torch.randn(2, 3, 32, 32)
    loaded.eval(), encoder.eval()
    # Equal weights, different memory formats: the runtime trains in channels_last, the loaded
    # copy is contiguous, and the two convolution kernels round differently.
    torch.testing.assert_close(loaded(x), encoder(x), rtol=1e-4, atol=1e-5)


def test_exact_resume(digit_episodes: list[Episode], tmp_path: Path) -> None:
    def run(out: str, steps: int) -> tuple[SARLTask, list[float]]:
        task = SARLTask(_config(), episodes=digit_episodes)
        result = fit(task, _run(tmp_path / out, steps, batch_size=2, checkpoint_every=2))
        return task, result.losses

    straight, losses = run("a", 4)
    run("b", 2)
    resumed, resumed_losses = run("b", 4)
    assert resumed_losses == losses[2:]
    assert params_equal(straight, resumed)


def test_wrong_encoder_is_refused() -> None:
    with pytest.raises(TypeError, match="ResNet tactile encoder"):
        SARLObjective(torch.nn.Linear(2, 2))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pretrains encoders"):
        SARLTask(_config(encoder="unit"))
    with pytest.raises(ValueError, match="did you mean 'objective.proj_dim'"):
        SARLTask(_config(objective={"proj_dimm": 8}))
