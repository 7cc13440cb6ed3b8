"""Shared helpers of the pretraining tests."""

from __future__ import annotations

import torch

from tactile_zoo.pretrain import PretrainObjective, TactileFrames
from tactile_zoo.pretrain.runner import _shard_generator


@torch.no_grad()
def fixed_batch_loss(
    objective: PretrainObjective, frames: TactileFrames, num_background_frames: int = 4
) -> float:
    """The objective's loss on one fixed batch with fixed augmentation (every frame of episode 0)."""
    pipeline = objective.input_pipeline(frames, num_background_frames)
    pairs = [(0, t) for t in range(0, len(frames.gripper_masks[0]), 3)]
    inputs = objective.prepare(frames.read(pairs, pipeline), _shard_generator(123, 0, 0))
    state = {k: v.clone() for k, v in objective.state_dict().items()}
    objective.train()
    loss, _ = objective(*inputs)
    objective.load_state_dict(state)  # the forward updated BatchNorm statistics / DINO centre sums
    if hasattr(objective, "_center_sum"):
        objective._center_sum, objective._center_count = None, 0
    return float(loss)


def params_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
