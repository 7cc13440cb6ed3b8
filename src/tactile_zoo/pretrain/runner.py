"""The pretraining loop shared by every objective: sampling, precision, DDP, checkpoints, resume.

One optimisation step consumes a *global batch* of ``batch_size`` ``(episode, frame)`` pairs
drawn by a :class:`~tactile_zoo.data.GripperGatedSampler` (each pair yields one sample per
tactile sensor). The global batch is split into ``world_size * grad_accum`` interleaved shards;
rank ``r`` runs shards ``r, r + world_size, ...`` as its micro-batches. Every random choice of a
shard (augmentations, crops, masks) comes from a generator seeded by ``(seed, step, shard)``, and
the sampler's draw is a function of ``(seed, epoch)``, so

- a run resumed from a checkpoint continues exactly as if it had not stopped, and
- ``N`` processes with ``grad_accum = 1`` compute the same update as one process with
  ``grad_accum = N`` (gradients are averaged over shards in both cases). Batch statistics
  (BatchNorm) are per shard in both; BatchNorm *running* statistics follow rank 0's shards under
  DDP and all shards in sequence in one process (they do not enter the training loss).
"""

from __future__ import annotations

import abc
import contextlib
import json
import logging
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from tqdm.auto import tqdm

from ..data.samplers import GripperGatedSampler
from ..transforms import TactilePipeline
from .frames import TactileFrames

logger = logging.getLogger(__name__)

AmpMode = Literal["auto", "off", "bf16", "fp16"]
STATE_DIR = "train_state"
STATE_FILE = "last.pt"
SUMMARY_FILE = "pretrain.json"


class PretrainObjective(nn.Module, abc.ABC):
    """Base class of a pretraining objective around a downstream tactile encoder.

    Subclasses set ``encoder`` (saved with ``save_pretrained`` at the end), ``default_lr`` and
    ``default_weight_decay``, and implement :meth:`input_pipeline`, :meth:`prepare` and
    :meth:`forward`; :meth:`after_step` runs once per optimiser step (EMA updates).
    """

    encoder: nn.Module
    default_lr: float = 1e-4
    default_weight_decay: float = 0.0
    optimizer_betas: tuple[float, float] = (0.9, 0.999)

    @abc.abstractmethod
    def input_pipeline(
        self, frames: TactileFrames, num_background_frames: int = 50
    ) -> TactilePipeline:
        """Preprocessing from raw frames (``frames.color_order``) to what :meth:`prepare` takes."""

    def prepare(self, x: torch.Tensor, generator: torch.Generator) -> tuple[Any, ...]:
        """Shard-level random augmentation of ``x`` (``(N, C, H, W)`` from :meth:`input_pipeline`).

        Returns the positional arguments of :meth:`forward` (tensors or dicts of tensors).
        """
        return (x,)

    def after_step(self, step: int) -> None:
        """Called after each optimiser step with the number of completed steps."""

    def begin_step(self, step: int) -> None:
        """Called before the micro-batches of step ``step`` (0-based); schedules go here."""

    def end_step(self) -> None:
        """Called after the micro-batches of a step and before the optimiser update."""

    def param_groups(self, lr: float, weight_decay: float) -> list[dict[str, Any]]:
        """Optimiser groups: weight decay on matrices/kernels, none on biases and norms."""
        decay, no_decay = [], []
        for p in self.parameters():
            if p.requires_grad:
                (decay if p.dim() >= 2 else no_decay).append(p)
        return [
            {"params": decay, "lr": lr, "weight_decay": weight_decay},
            {"params": no_decay, "lr": lr, "weight_decay": 0.0},
        ]


@dataclass
class PretrainConfig:
    """Loop settings.

    Attributes:
        steps: Optimiser steps in total (a resumed run continues up to this number).
        batch_size: ``(episode, frame)`` pairs per step over all processes; each pair yields one
            sample per tactile sensor. Must be divisible by ``world_size * grad_accum``.
        grad_accum: Micro-batches per process and step.
        lr: Learning rate (``None``: the objective's default).
        weight_decay: AdamW weight decay (``None``: the objective's default).
        grad_clip: Max global gradient norm, or ``None``.
        closed_fraction: Fraction of frames drawn from closed-gripper periods (paper: 0.95).
        samples_per_epoch: Pairs per sampler epoch (``None``: the number of frames).
        seed: Seed of the sampler, augmentations and initialisation.
        amp: ``"auto"`` (bf16 autocast on CUDA devices that support it, else fp16 with a grad
            scaler on CUDA, off on CPU), ``"bf16"``, ``"fp16"`` (CUDA only) or ``"off"``.
        checkpoint_every: Steps between training-state checkpoints (always at the end).
        log_every: Steps between metric log lines.
        num_background_frames: Blank frames averaged into each stream's background.
        device: Torch device (``None``: the local CUDA device if any, else CPU).
    """

    steps: int = 1000
    batch_size: int = 64
    grad_accum: int = 1
    lr: float | None = None
    weight_decay: float | None = None
    grad_clip: float | None = None
    closed_fraction: float = 0.95
    samples_per_epoch: int | None = None
    seed: int = 0
    amp: AmpMode = "auto"
    checkpoint_every: int = 100
    log_every: int = 10
    num_background_frames: int = 50
    device: str | None = None

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "grad_accum", "checkpoint_every", "log_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"PretrainConfig.{name}: expected a positive int, got {value!r}")
        if self.amp not in ("auto", "off", "bf16", "fp16"):
            raise ValueError(f"PretrainConfig.amp: expected auto/off/bf16/fp16, got {self.amp!r}")


@dataclass
class PretrainResult:
    """What :func:`run_pretraining` returns.

    Attributes:
        out_dir: The output folder (loadable by ``create_encoder(name, checkpoint=out_dir)``).
        history: One dict of step-mean metrics per completed step of this call.
        encoder: The trained encoder (in eval mode, on the training device).
        resumed_from: Step the run resumed from (0 for a fresh run).
    """

    out_dir: Path
    history: list[dict[str, float]] = field(default_factory=list)
    encoder: nn.Module | None = None
    resumed_from: int = 0


def _dist_info() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def maybe_init_distributed() -> bool:
    """Join the process group torchrun describes (``WORLD_SIZE`` > 1); return whether we did."""
    if not dist.is_available() or dist.is_initialized():
        return False
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    dist.init_process_group(backend=backend)
    if torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True


def _device(config: PretrainConfig) -> torch.device:
    if config.device is not None:
        return torch.device(config.device)
    if torch.cuda.is_available():
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def _autocast(
    mode: AmpMode, device: torch.device
) -> tuple[contextlib.AbstractContextManager[Any], bool]:
    """The autocast context for ``mode`` and whether a gradient scaler is needed (fp16)."""
    if mode == "auto":
        if device.type != "cuda":
            return contextlib.nullcontext(), False
        mode = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    if mode == "off":
        return contextlib.nullcontext(), False
    if mode == "fp16" and device.type != "cuda":
        raise ValueError("amp='fp16' needs a CUDA device; use amp='bf16' or 'off' on the CPU")
    dtype = torch.bfloat16 if mode == "bf16" else torch.float16
    return torch.autocast(device_type=device.type, dtype=dtype), mode == "fp16"


def _shard_generator(seed: int, step: int, shard: int) -> torch.Generator:
    # A fixed odd-multiplier mix keeps (seed, step, shard) triples on distinct streams.
    mixed = (seed * 1_000_003 + step * 7_919 + shard * 104_729) % (2**63 - 1)
    return torch.Generator().manual_seed(mixed)


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _reduce_logs(logs: dict[str, float], world_size: int, device: torch.device) -> dict[str, float]:
    if world_size == 1 or not logs:
        return logs
    keys = sorted(logs)
    t = torch.tensor([logs[k] for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return {k: float(v) / world_size for k, v in zip(keys, t.tolist(), strict=True)}


class _Batches:
    """Global batches of ``(episode, frame)`` pairs, a pure function of the step number."""

    def __init__(self, frames: TactileFrames, config: PretrainConfig) -> None:
        per_epoch = config.samples_per_epoch or frames.num_frames
        per_epoch = max(per_epoch, config.batch_size)
        self.sampler = GripperGatedSampler(
            frames.gripper_masks,
            per_epoch,
            closed_fraction=config.closed_fraction,
            seed=config.seed,
        )
        self.batch = config.batch_size
        self.steps_per_epoch = per_epoch // config.batch_size
        self._cache: tuple[int, np.ndarray] | None = None

    def at(self, step: int) -> np.ndarray:
        epoch, pos = divmod(step, self.steps_per_epoch)
        if self._cache is None or self._cache[0] != epoch:
            self._cache = (epoch, self.sampler.global_indices(epoch))
        return self._cache[1][pos * self.batch : (pos + 1) * self.batch]


def run_pretraining(
    objective: PretrainObjective,
    frames: TactileFrames,
    out_dir: str | Path,
    config: PretrainConfig | None = None,
    *,
    resume: bool = True,
) -> PretrainResult:
    """Train ``objective`` on ``frames``; write checkpoints and the final encoder to ``out_dir``.

    ``out_dir`` receives ``config.json`` + ``model.safetensors`` of the trained encoder (its
    ``save_pretrained``), ``pretrain.json`` (settings and last metrics) and
    ``train_state/last.pt`` (everything needed to resume: objective and optimiser state, step).
    With ``resume`` and an existing ``train_state/last.pt`` the run continues from it.
    Under ``torch.distributed`` (initialised by the caller or by torchrun's environment) the
    objective is wrapped in ``DistributedDataParallel`` and only rank 0 writes files.
    """
    config = config or PretrainConfig()
    maybe_init_distributed()
    rank, world = _dist_info()
    shards = world * config.grad_accum
    if config.batch_size % shards:
        raise ValueError(
            f"batch_size ({config.batch_size}) must be divisible by world_size * grad_accum "
            f"({world} * {config.grad_accum} = {shards})"
        )
    out = Path(out_dir)
    state_path = out / STATE_DIR / STATE_FILE
    device = _device(config)
    objective.to(device)
    lr = config.lr if config.lr is not None else objective.default_lr
    wd = config.weight_decay if config.weight_decay is not None else objective.default_weight_decay
    optimizer = torch.optim.AdamW(
        objective.param_groups(lr, wd), lr=lr, betas=objective.optimizer_betas
    )
    autocast, needs_scaler = _autocast(config.amp, device)
    scaler = torch.amp.GradScaler(device.type, enabled=needs_scaler)

    start = 0
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        objective.load_state_dict(state["objective"])
        optimizer.load_state_dict(state["optimizer"])
        scaler.load_state_dict(state["scaler"])
        start = int(state["step"])
        logger.info("resuming pretraining from %s at step %d", state_path, start)
    model: nn.Module = objective
    if world > 1:
        model = DistributedDataParallel(objective, broadcast_buffers=False)
    pipeline = objective.input_pipeline(frames, config.num_background_frames)
    batches = _Batches(frames, config)
    result = PretrainResult(out_dir=out, resumed_from=start)
    if rank == 0:
        (out / STATE_DIR).mkdir(parents=True, exist_ok=True)

    def save_state(step: int) -> None:
        if rank != 0:
            return
        _atomic_save(
            {
                "objective": objective.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scaler": scaler.state_dict(),
                "step": step,
                "config": json.dumps(asdict(config)),
            },
            state_path,
        )

    bar = tqdm(
        total=config.steps,
        initial=start,
        desc=f"pretrain {type(objective).__name__}",
        disable=rank != 0 or not sys.stderr.isatty(),
    )
    objective.train()
    for step in range(start, config.steps):
        pairs = batches.at(step)
        objective.begin_step(step)
        optimizer.zero_grad(set_to_none=True)
        logs: dict[str, float] = {}
        for micro in range(config.grad_accum):
            shard = rank + world * micro
            x = frames.read(pairs[shard::shards], pipeline)
            inputs = objective.prepare(x, _shard_generator(config.seed, step, shard))
            inputs = _to_device(inputs, device)
            sync = micro == config.grad_accum - 1 or world == 1
            ctx = (
                model.no_sync()
                if (not sync and isinstance(model, DistributedDataParallel))
                else contextlib.nullcontext()
            )
            with ctx:
                with autocast:
                    loss, parts = model(*inputs)
                scaler.scale(loss.float() / config.grad_accum).backward()
            for k, v in {"loss": loss, **parts}.items():
                logs[k] = logs.get(k, 0.0) + float(v.detach()) / config.grad_accum
        objective.end_step()
        if config.grad_clip is not None:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(objective.parameters(), config.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        objective.after_step(step + 1)
        logs = _reduce_logs(logs, world, device)
        if not all(math.isfinite(v) for v in logs.values()):
            raise FloatingPointError(f"pretraining diverged at step {step}: {logs}")
        result.history.append({"step": float(step + 1), **logs})
        bar.update(1)
        bar.set_postfix(loss=f"{logs['loss']:.4f}")
        if (step + 1) % config.log_every == 0 or step + 1 == config.steps:
            logger.info(
                "step %d/%d %s",
                step + 1,
                config.steps,
                " ".join(f"{k}={v:.5g}" for k, v in logs.items()),
            )
        if (step + 1) % config.checkpoint_every == 0 and step + 1 < config.steps:
            save_state(step + 1)
    bar.close()
    save_state(config.steps)
    encoder = objective.encoder
    if rank == 0:
        encoder.save_pretrained(out)  # type: ignore[operator]
        summary = {
            "objective": type(objective).__name__,
            "config": asdict(config),
            "world_size": world,
            "last": result.history[-1] if result.history else None,
        }
        (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if world > 1:
        dist.barrier()
    result.encoder = encoder.eval()
    return result


def _to_device(inputs: tuple[Any, ...], device: torch.device) -> tuple[Any, ...]:
    def move(v: Any) -> Any:
        if isinstance(v, torch.Tensor):
            return v.to(device, non_blocking=True)
        if isinstance(v, dict):
            return {k: move(x) for k, x in v.items()}
        if isinstance(v, tuple | list):
            return type(v)(move(x) for x in v)
        return v

    return tuple(move(v) for v in inputs)


def iter_history(result: PretrainResult, key: str) -> Iterator[float]:
    """The values of metric ``key`` over the steps of ``result``."""
    for row in result.history:
        yield row[key]


__all__ = [
    "PretrainConfig",
    "PretrainObjective",
    "PretrainResult",
    "maybe_init_distributed",
    "run_pretraining",
]
