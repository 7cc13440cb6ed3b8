"""Two gloo processes on CPU compute the same SARL steps as one process on the same global batch."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

import tactile_zoo as tz
from tactile_zoo.pretrain import (
    PretrainConfig,
    SARLObjective,
    SARLObjectiveConfig,
    TactileFrames,
    run_pretraining,
)

from .conftest import build_episodes

ENC = {"img_size": (32, 32)}
OBJ = {"proj_hidden": 128, "pred_hidden": 64, "proj_dim": 32}
STEPS, BATCH = 2, 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _objective() -> SARLObjective:
    torch.manual_seed(0)
    return SARLObjective(tz.create_encoder("sarl", **ENC), SARLObjectiveConfig(**OBJ))


def _worker(rank: int, world: int, port: int, samples: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world
    )
    try:
        frames = TactileFrames(build_episodes(Path(samples)))
        config = PretrainConfig(steps=STEPS, batch_size=BATCH, num_background_frames=4, lr=2e-3)
        result = run_pretraining(_objective(), frames, out, config)
        if rank == 0:
            (Path(out) / "history.json").write_text(json.dumps(result.history))
    finally:
        dist.destroy_process_group()


def _trainable_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    # BatchNorm running statistics follow rank 0's shard under DDP (see runner docs); they do not
    # enter the training loss, so the comparison covers every parameter (online, EMA target, PPDA).
    skip = ("running_mean", "running_var", "num_batches_tracked")
    return {k: v for k, v in state.items() if not k.endswith(skip)}


@pytest.mark.slow
def test_two_process_gloo_matches_single_process(digit_samples_dir: Path, tmp_path: Path) -> None:
    ddp_out = tmp_path / "ddp"
    mp.start_processes(
        _worker,
        args=(2, _free_port(), str(digit_samples_dir), str(ddp_out)),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    frames = TactileFrames(build_episodes(digit_samples_dir))
    single = _objective()
    config = PretrainConfig(
        steps=STEPS, batch_size=BATCH, grad_accum=2, num_background_frames=4, lr=2e-3
    )
    result = run_pretraining(single, frames, tmp_path / "single", config)

    ddp_history = json.loads((ddp_out / "history.json").read_text())
    for a, b in zip(ddp_history, result.history, strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5, abs=1e-6)
    ddp_state = torch.load(ddp_out / "train_state" / "last.pt", weights_only=True)["objective"]
    ours = _trainable_state(single.state_dict())
    theirs = _trainable_state(ddp_state)
    assert ours.keys() == theirs.keys()
    worst = max(float((ours[k].float() - theirs[k].float()).abs().max()) for k in ours)
    assert worst < 1e-5, worst
    # The process-0 output folder is a loadable encoder.
    loaded = tz.create_encoder("sarl", checkpoint=ddp_out, **ENC)
    assert torch.allclose(
        loaded.state_dict()["backbone.conv1.weight"],
        single.encoder.state_dict()["backbone.conv1.weight"],
        atol=1e-5,
    )
