"""Sparsh adaptation (DINO): masked register embedding, crops, a short run from released-layout weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from torch.utils.data import default_collate

import tactile_zoo as tz
from tactile_zoo.analysis import linear_probe
from tactile_zoo.data import Episode
from tactile_zoo.training import RunConfig, fit
from tactile_zoo.training.checkpoint import seed_everything
from tactile_zoo.training.dino import (
    DINOObjective,
    DINOObjectiveConfig,
    DINOTask,
    register_embedding,
    sample_block_masks,
)
from tactile_zoo.training.encoder_task import EncoderPretrainConfig

from ..conftest import GOLDENS_DIR
from .conftest import (
    NUM_BG,
    TINY_DINO_HEAD,
    TINY_SPARSH,
    build_episodes,
    fixed_batch_loss,
    params_equal,
)

pytestmark = pytest.mark.usefixtures("one_thread")

GOLDEN_WEIGHTS = GOLDENS_DIR / "sparsh" / "weights.safetensors"
# The golden's architecture; the weights are size-independent, so a small input keeps it fast.
TINY = TINY_SPARSH
TINY_HEAD = TINY_DINO_HEAD
# For the decrease check the target is held still (no teacher EMA, no centre update), so the
# loss on a fixed batch is a fixed function of the student; the EMA and centring are checked
# separately below. With them on, DINO's loss first rises while the centre builds up.
STILL = {**TINY_HEAD, "ema": 1.0, "center_momentum": 1.0}


def test_unmasked_register_embedding_equals_encoder_output() -> None:
    enc = tz.create_encoder("sparsh", **TINY).eval()
    x = torch.rand(2, 6, 64, 48)
    with torch.no_grad():
        assert torch.allclose(register_embedding(enc, x), enc(x)[:, 0], atol=1e-5)
        # Keeping every token in order is the same as no selection.
        keep = torch.arange(12).expand(2, 12)
        assert torch.allclose(register_embedding(enc, x, keep), enc(x)[:, 0], atol=1e-5)


@given(
    batch=st.integers(1, 4), h=st.integers(2, 20), w=st.integers(2, 15), seed=st.integers(0, 999)
)
def test_block_masks_are_in_grid_blocks(batch: int, h: int, w: int, seed: int) -> None:
    masks = sample_block_masks(batch, (h, w), 3, (0.1, 0.48), torch.Generator().manual_seed(seed))
    assert masks.shape[:2] == (3, batch)
    assert masks.min() >= 0 and masks.max() < h * w
    rows, cols = masks // w, masks % w
    k = masks.shape[-1]
    bh = int(rows[0, 0].max() - rows[0, 0].min()) + 1
    bw = int(cols[0, 0].max() - cols[0, 0].min()) + 1
    assert bh * bw == k  # a full rectangle, no duplicates
    assert all(len(set(m.tolist())) == k for m in masks.reshape(-1, k))


def test_dino_adaptation_decreases_and_loads_back(
    digit_episodes: list[Episode], tmp_path: Path
) -> None:
    config = EncoderPretrainConfig(
        encoder_kwargs=TINY, objective=STILL, init=str(GOLDEN_WEIGHTS), lr=1e-3,
        num_background_frames=NUM_BG,
    )  # fmt: skip
    task = DINOTask(config, episodes=digit_episodes)
    out = tmp_path / "out"
    result = fit(
        task, RunConfig(output_dir=str(out), steps=8, batch_size=2, amp="off", device="cpu")
    )
    released = tz.create_encoder("sparsh", checkpoint=GOLDEN_WEIGHTS, **TINY)
    adapted = tz.create_encoder("sparsh", checkpoint=out / "export", **TINY)
    assert params_equal(adapted, task.objective.encoder)
    assert not params_equal(adapted, released)
    # The runtime seeds, then builds the objective: the same two calls rebuild its start.
    seed_everything(0)
    start = DINOTask(config).build_objective()
    assert params_equal(start.encoder, released)
    trained = task.objective
    # Same teacher temperature for both evaluations.
    start.schedule(8), trained.schedule(8)
    assert fixed_batch_loss(trained, task) < fixed_batch_loss(start, task)
    assert result.history[-1]["teacher_temp"] == pytest.approx(
        DINOObjectiveConfig(**TINY_HEAD).teacher_temp
    )


def test_sparsh_encoders_and_pretrained_flag() -> None:
    assert DINOTask(EncoderPretrainConfig(encoder="sparsh_small")).encoder_name == "sparsh_small"
    with pytest.raises(ValueError, match="pretrains encoders"):
        DINOTask(EncoderPretrainConfig(encoder="unit"))
    # pretrained: false starts from random weights instead of fetching the released ones.
    task = DINOTask(EncoderPretrainConfig(encoder_kwargs={**TINY, "pretrained": False}))
    assert isinstance(task.build_objective(), DINOObjective)


def test_teacher_ema_and_centre_updates() -> None:
    cfg = DINOObjectiveConfig(**TINY_HEAD)
    obj = DINOObjective(tz.create_encoder("sparsh", **TINY), cfg)
    assert params_equal(obj.encoder, obj.teacher_encoder) and params_equal(
        obj.head, obj.teacher_head
    )
    before = [p.clone() for p in obj.teacher_head.parameters()]
    with torch.no_grad():
        for p in obj.head.parameters():
            p.add_(1.0)
    obj.update_teacher()
    for b, t, s in zip(before, obj.teacher_head.parameters(), obj.head.parameters(), strict=True):
        assert torch.allclose(t, cfg.ema * b + (1 - cfg.ema) * s)
    x = torch.rand(3, 6, 64, 48)
    inputs = obj.prepare(x, torch.Generator().manual_seed(0))
    assert inputs[1].shape[:2] == (2, 3) and inputs[2].shape[:2] == (8, 3)
    obj.schedule(0)
    _, parts = obj(*inputs)
    assert float(parts["teacher_temp"]) == pytest.approx(cfg.teacher_temp_start)
    with torch.no_grad():
        t_out = obj.teacher_head(obj._embed(obj.teacher_encoder, x, inputs[1]))
    obj.update_center()
    assert torch.allclose(
        obj.center, (1 - cfg.center_momentum) * t_out.mean(0, keepdim=True), atol=1e-6
    )
    assert cfg.teacher_temperature(2) == 0.5 * (cfg.teacher_temp_start + cfg.teacher_temp)


def test_shipped_settings_learn_a_contact_probe(tmp_path: Path) -> None:
    # DINOObjectiveConfig's defaults (EMA teacher 0.998, centre momentum 0.9, teacher
    # temperature 0.04 warming up over 1000 steps, student 0.1, 2 global + 8 local crops, lr
    # 1e-4), only the head narrowed for the CPU. After 30 steps from the released-layout
    # weights, a linear probe on the frozen register embedding tells contact from no contact
    # better than on the starting weights (held-out R^2 averaged over 8 splits: about 0.933 ->
    # 0.946-0.955 over training seeds 0-3).
    episodes = build_episodes(n=4)
    config = EncoderPretrainConfig(
        encoder_kwargs=TINY, init=str(GOLDEN_WEIGHTS), num_background_frames=NUM_BG,
        objective={"out_dim": 1024, "hidden_dim": 256, "bottleneck_dim": 64},
    )  # fmt: skip
    shipped = DINOObjectiveConfig(out_dim=1024, hidden_dim=256, bottleneck_dim=64)
    task = DINOTask(config, episodes=episodes)
    fit(task, RunConfig(output_dir=str(tmp_path / "out"), steps=30, batch_size=4, amp="off",
                        device="cpu", checkpoint_every=0))  # fmt: skip
    assert task.objective.config == shipped
    seed_everything(0)
    start = DINOTask(config).build_objective()
    # The teacher followed the student and the centre moved: both mechanisms were on.
    assert not params_equal(task.objective.teacher_encoder, start.teacher_encoder)
    assert not params_equal(task.objective.teacher_encoder, task.objective.encoder)
    assert task.objective.center.abs().sum() > 0

    data = task.dataset()
    items = [(e, t) for e in range(len(episodes)) for t in range(int(data.episode_lengths[e]))]
    x = task.stack_sensors(default_collate([data[i] for i in items]))
    contact = np.repeat([float(episodes[e].gripper_closed[t]) for e, t in items], 2)

    def probe(encoder: torch.nn.Module) -> float:
        encoder.eval()
        with torch.no_grad():
            features = register_embedding(encoder, x).numpy()
        return float(np.mean([linear_probe(features, contact, seed=s) for s in range(8)]))

    before, after = probe(start.encoder), probe(task.objective.encoder)
    assert after > before + 0.005, (before, after)
