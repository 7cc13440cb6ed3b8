"""Encoder-pretraining fixtures: real-frame DIGIT episodes and tiny configs of sarl/unit/sparsh.

- ``digit_episodes`` / ``digit_episode_dir``: a small demonstration set of generated DIGIT
  contact frames on the bundled background (:func:`build_episodes`), for the tests that check an
  objective learns.
- :func:`tiny_pretrain_config` (a flat config mapping, as in a config file) and
  :func:`tiny_pretrain_task` (``(task, RunConfig)``), with :func:`tiny_pretrain_episodes` (random
  frames, always available): a fast run of each pretraining task for the runtime's tests.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from tactile_zoo.data import Episode, write_episode
from tactile_zoo.data.synthetic import digit_contact_frames
from tactile_zoo.training import RunConfig
from tactile_zoo.training.config import split_config
from tactile_zoo.training.encoder_task import EncoderPretrainTask, PretrainObjective
from tactile_zoo.training.registry import TRAINING_TASKS

T = 24
SENSORS = ("left", "right")
NUM_BG = 4

#: Tiny architectures shared by the pretraining tests.
TINY_SARL = {"img_size": [32, 32]}
TINY_SARL_OBJECTIVE = {"proj_hidden": 128, "pred_hidden": 64, "proj_dim": 32}
TINY_UNIT = {"ch": 32, "ch_mult": [1, 2], "num_res_blocks": 1, "attn_resolutions": [16],
             "resolution": 32, "n_embed": 16, "img_size": [32, 24]}  # fmt: skip
# The Sparsh golden's architecture (96-d tokens, 2 blocks) on a small portrait input.
TINY_SPARSH = {"embed_dim": 96, "depth": 2, "num_heads": 2, "img_size": [64, 48]}
TINY_DINO_HEAD = {"out_dim": 256, "hidden_dim": 64, "bottleneck_dim": 32, "teacher_warmup_steps": 4}

#: Task name -> its tiny task settings (EncoderPretrainConfig fields).
TINY_PRETRAIN: dict[str, dict[str, Any]] = {
    "sarl": {"encoder_kwargs": TINY_SARL, "objective": TINY_SARL_OBJECTIVE},
    "unit": {"encoder_kwargs": TINY_UNIT},
    "sparsh": {
        "encoder_kwargs": {**TINY_SPARSH, "pretrained": False},
        "objective": {**TINY_DINO_HEAD, "num_local": 2},
    },
}


def tiny_pretrain_config(name: str, output_dir: str | Path, **overrides: Any) -> dict[str, Any]:
    """A flat config (``task`` + runtime + task fields) of a fast run of task ``name``
    (``sarl``, ``unit`` or ``sparsh``): 2 steps of 2 pairs on the CPU, fp32, a checkpoint every
    step; ``overrides`` replace any key."""
    values: dict[str, Any] = {
        "task": name,
        "output_dir": str(output_dir),
        "steps": 2,
        "batch_size": 2,
        "checkpoint_every": 1,
        "log_every": 1,
        "amp": "off",
        "device": "cpu",
        "num_background_frames": NUM_BG,
        **{k: dict(v) for k, v in TINY_PRETRAIN[name].items()},
    }
    values.update(overrides)
    return values


def tiny_pretrain_episodes(n: int = 2, seed: int = 0) -> list[Episode]:
    """``n`` in-memory episodes of ``T`` steps with two random 64x48 tactile streams."""
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(n):
        closed = np.zeros(T, dtype=bool)
        closed[6:20] = True
        tactile = rng.integers(0, 256, (len(SENSORS), T, 64, 48, 3), dtype=np.uint8)
        episodes.append(
            Episode(
                images={},
                tactile=dict(zip(SENSORS, tactile, strict=True)),
                qpos=rng.normal(size=(T, 2)).astype(np.float32),
                gripper_closed=closed,
                action=rng.normal(size=(T, 2)).astype(np.float32),
                task="test",
            )
        )
    return episodes


def tiny_pretrain_task(
    name: str, output_dir: str | Path, episodes: list[Episode] | None = None, **overrides: Any
) -> tuple[EncoderPretrainTask, RunConfig]:
    """``(task, run)`` of :func:`tiny_pretrain_config` on ``episodes`` (default
    :func:`tiny_pretrain_episodes`): ``fit(*tiny_pretrain_task("sarl", tmp_path / "a"))``."""
    values = tiny_pretrain_config(name, output_dir, **overrides)
    cls = TRAINING_TASKS.get(values.pop("task"))
    run, config = split_config(values, cls.config_class)
    episodes = tiny_pretrain_episodes() if episodes is None else episodes
    return cls(config, episodes=episodes), run


# --------------------------------------------------------------------------- DIGIT frames


def _augment(frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    # Small shifts and gain changes: a contact seen from slightly different poses and lighting.
    dy, dx = rng.integers(-6, 7, size=2)
    shifted = np.roll(frame, (int(dy), int(dx)), axis=(0, 1)).astype(np.float32)
    gain = rng.uniform(0.9, 1.1)
    return np.clip(shifted * gain + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)


def build_episodes(n: int = 2, seed: int = 0) -> list[Episode]:
    """``n`` episodes of ``T`` steps: blank frames while open, indented frames while closed.

    The frames are :func:`tactile_zoo.data.synthetic.digit_contact_frames` (six contacts on the
    bundled blank DIGIT frame), so the set needs no file outside the repository.
    """
    rng = np.random.default_rng(seed)
    contacts, blank = digit_contact_frames(6, seed=seed)
    episodes = []
    for _ in range(n):
        closed = np.zeros(T, dtype=bool)
        closed[6:20] = True
        tactile = {}
        for s in SENSORS:
            frames = [
                _augment(contacts[rng.integers(len(contacts))] if c else blank, rng) for c in closed
            ]
            tactile[s] = np.stack(frames)
        episodes.append(
            Episode(
                images={},
                tactile=tactile,
                qpos=rng.normal(size=(T, 8)).astype(np.float32),
                gripper_closed=closed,
                action=rng.normal(size=(T, 8)).astype(np.float32),
                task="test",
            )
        )
    return episodes


@pytest.fixture()
def digit_episodes() -> list[Episode]:
    return build_episodes()


@pytest.fixture()
def digit_episode_dir(tmp_path: Path) -> Path:
    root = tmp_path / "episodes"
    root.mkdir()
    for i, ep in enumerate(build_episodes()):
        write_episode(root / f"episode_{i:06d}.hdf5", ep)
    return root


# --------------------------------------------------------------------------- helpers


@torch.no_grad()
def fixed_batch_loss(
    objective: PretrainObjective, task: EncoderPretrainTask, augmentations: int = 4
) -> float:
    """``objective``'s mean loss on one fixed batch (every third frame of episode 0 of the set-up
    ``task``'s data) under ``augmentations`` fixed random augmentations; the objective's state is
    left unchanged. Averaging over augmentations keeps the before/after comparison of a short run
    from hinging on one draw of views or crops."""
    data = task.dataset()
    batch = default_collate([data[(0, t)] for t in range(0, int(data.episode_lengths[0]), 3)])
    x = task.stack_sensors(batch)
    state = {k: v.clone() for k, v in objective.state_dict().items()}
    objective.train()
    losses = []
    for seed in range(augmentations):
        inputs = objective.prepare(x, torch.Generator().manual_seed(seed))
        losses.append(float(objective(*inputs)[0]))
        # The forward updated BatchNorm statistics / DINO centre sums.
        objective.load_state_dict(state)
        if hasattr(objective, "_center_sum"):
            objective._center_sum, objective._center_count = None, 0
    return sum(losses) / len(losses)


def params_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
