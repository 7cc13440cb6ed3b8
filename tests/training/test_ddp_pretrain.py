"""Two gloo processes on CPU compute the same SARL steps as one process on the same global batch."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

import tactile_zoo as tz
from tactile_zoo.training import RunConfig, fit
from tactile_zoo.training.checkpoint import latest_checkpoint, load_checkpoint
from tactile_zoo.training.encoder_task import EncoderPretrainConfig
from tactile_zoo.training.sarl import SARLTask

from .conftest import NUM_BG, TINY_SARL, TINY_SARL_OBJECTIVE, build_episodes

STEPS, BATCH = 2, 4


def _fit(out: str, grad_accum: int = 1) -> tuple[SARLTask, list[float]]:
    config = EncoderPretrainConfig(
        encoder_kwargs=TINY_SARL, objective=TINY_SARL_OBJECTIVE, lr=2e-3,
        num_background_frames=NUM_BG,
    )  # fmt: skip
    task = SARLTask(config, episodes=build_episodes())
    run = RunConfig(
        output_dir=out, steps=STEPS, batch_size=BATCH, grad_accum=grad_accum, amp="off",
        device="cpu",
    )  # fmt: skip
    return task, fit(task, run).losses


def _worker(rank: int, world: int, port: int, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world
    )
    try:
        _, losses = _fit(out)
        if rank == 0:
            (Path(out) / "losses.json").write_text(json.dumps(losses))
    finally:
        dist.destroy_process_group()


def _trainable_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    # BatchNorm running statistics follow rank 0's shard under DDP; they do not enter the
    # training loss, so the comparison covers every parameter (online, EMA target, PPDA).
    skip = ("running_mean", "running_var", "num_batches_tracked")
    return {k: v for k, v in state.items() if not k.endswith(skip)}


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
def test_two_process_gloo_matches_single_process(tmp_path: Path, free_port: int) -> None:
    ddp_out = tmp_path / "ddp"
    mp.start_processes(
        _worker,
        args=(2, free_port, str(ddp_out)),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    single, losses = _fit(str(tmp_path / "single"), grad_accum=2)

    ddp_losses = json.loads((ddp_out / "losses.json").read_text())
    assert ddp_losses == pytest.approx(losses, rel=1e-5, abs=1e-6)
    checkpoint = latest_checkpoint(ddp_out)
    assert checkpoint is not None and checkpoint.name == f"step_{STEPS:08d}"
    ddp_state = load_checkpoint(checkpoint)["task"]["state_dict"]
    ours = _trainable_state(single.state_dict())
    theirs = _trainable_state(ddp_state)
    assert ours.keys() == theirs.keys()
    worst = max(float((ours[k].float() - theirs[k].float()).abs().max()) for k in ours)
    assert worst < 1e-5, worst
    # The process-0 export is a loadable encoder.
    loaded = tz.create_encoder("sarl", checkpoint=ddp_out / "export", **TINY_SARL)
    assert torch.allclose(
        loaded.state_dict()["backbone.conv1.weight"],
        single.objective.encoder.state_dict()["backbone.conv1.weight"],
        atol=1e-5,
    )
