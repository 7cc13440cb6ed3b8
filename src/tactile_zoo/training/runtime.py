"""The one training loop: :func:`fit` drives any :class:`~.task.TrainingTask`.

What it guarantees for every task:

- **Exact resume.** The batches are a pure function of ``(seed, step)``, random augmentation is
  seeded by ``(seed, step, shard)``, and a checkpoint stores the task's state, the optimiser,
  the gradient scaler and every rank's torch / numpy / python / CUDA RNG, so ``N`` straight steps
  and ``N / 2`` steps + resume give the same losses. A resume whose settings differ from the
  checkpoint's outside the allowed list (:attr:`RunConfig.RESUMABLE` + the task's) is refused,
  naming the field; ``metrics.jsonl`` is truncated to the resumed step (one row per step).
- **Data parallel = one process.** Under ``torchrun`` the task is wrapped in
  ``DistributedDataParallel`` (gloo on CPU, NCCL on CUDA); the global batch is split by the one
  rule of :mod:`tactile_zoo.data.samplers`, so ``W`` processes compute the update of one
  process with ``grad_accum = W``. Only rank 0 writes files.
- **Mixed precision, accumulation, clipping**: autocast (bf16, or fp16 with a gradient scaler),
  ``no_sync`` on all but the last micro-batch, global-norm clipping.
- **Speed settings for every task** (:mod:`.speed`): fused AdamW where torch has it for the
  device (else foreach), channels-last weights (``RunConfig.channels_last``), frozen BatchNorms
  folded into their convolutions while training (``RunConfig.fold_frozen_bn``), and the opt-in
  ``torch.compile`` (``RunConfig.compile``).
- **Loud failures**: a non-finite loss stops the run naming the step; Ctrl-C, SIGTERM or SIGHUP
  in a one-process run writes a checkpoint of the last completed step (unless it is already
  saved) and logs how to resume.
- **No kill strands a run** (:mod:`.checkpoint`): checkpoints and the final export appear only
  complete; resume takes the newest complete checkpoint, and a run killed during its final
  export writes the export when it runs again.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from ..config_files import to_plain
from ..constants import CHECKPOINT_MODEL_DIR, EXPORT_DIR, METRICS_FILE, RUN_CONFIG_FILE
from ..data.samplers import ShardedBatchSampler
from ..hub import CheckpointFormatError
from ..signals import terminate_as_interrupt
from . import distributed
from .checkpoint import (
    TrainingStateError,
    atomic_write_text,
    export_complete,
    latest_checkpoint,
    load_checkpoint,
    previous_checkpoint,
    resume_checkpoint,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    truncate_metrics,
    write_export,
)
from .config import RunConfig, check_same_settings
from .speed import build_adamw, compile_model, folded_frozen_batchnorm, to_channels_last
from .task import TrainingTask

logger = logging.getLogger(__name__)


@dataclass
class FitResult:
    """What :func:`fit` returns (on every rank).

    Attributes:
        losses: Global-batch training loss of each step run in this call.
        history: The ``metrics.jsonl`` rows of this call (one per step).
        validation: Step -> validation metrics.
        start_step: First step run in this call (> 0 after a resume).
        steps: Steps completed in total.
        output_dir: The run folder.
        export_dir: The final artefact (``output_dir/export``).
        rank: This process's rank; only rank 0 wrote files.
    """

    losses: list[float]
    history: list[dict[str, float]]
    validation: dict[int, dict[str, float]]
    start_step: int
    steps: int
    output_dir: Path
    export_dir: Path
    rank: int = 0
    extras: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- precision


@functools.cache
def cpu_bf16_patch_conv_ok() -> bool:
    """Whether bf16 autocast computes a patchify convolution correctly on this CPU.

    torch 2.14.1's oneDNN bf16 ``Conv2d`` with kernel = stride = 16 and an even number of input
    channels >= 4 returns wrong values on some Intel AMX CPUs (Sparsh's 6-channel patch
    embedding hits it). Detected, never assumed: one small convolution against fp32.
    """
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(1, 6, 32, 32, generator=gen)
    w = torch.randn(8, 6, 16, 16, generator=gen) / 40
    ref = torch.nn.functional.conv2d(x, w, stride=16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = torch.nn.functional.conv2d(x, w, stride=16).float()
    return bool((got - ref).norm() <= 2e-2 * ref.norm())


def cpu_has_native_bf16() -> bool:
    return any(
        bool(getattr(torch.cpu, name, lambda: False)())
        for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    )


def resolve_amp(mode: str, device: torch.device) -> tuple[torch.dtype | None, bool]:
    """``(autocast dtype or None, whether a GradScaler is needed)`` for ``RunConfig.amp``.

    Raises:
        ValueError: ``"fp16"`` off CUDA, or ``"bf16"`` on a device without native bf16 (a CPU
            without AVX512-BF16 / AMX, a GPU before Ampere), where torch would emulate it at a
            fraction of fp32's speed.
    """
    if mode == "fp16" and device.type != "cuda":
        raise ValueError("amp='fp16' needs a CUDA device; use amp='bf16' or 'off' on the CPU")
    if mode == "bf16" and device.type == "cpu" and not cpu_has_native_bf16():
        raise ValueError(
            "amp='bf16': this CPU has no native bf16 (neither AVX512-BF16 nor AMX), so bf16 "
            "would be emulated and slower than fp32; use amp='off' (or 'auto')"
        )
    if mode == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError(
            f"amp='bf16': {torch.cuda.get_device_name(device)} has no bf16 support; use "
            "amp='fp16' or 'off' (or 'auto')"
        )
    if mode == "auto":
        if device.type == "cuda":
            mode = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
        elif device.type == "cpu" and cpu_has_native_bf16():
            mode = "bf16" if cpu_bf16_patch_conv_ok() else "off"
            if mode == "off":
                logger.warning(
                    "amp=auto: this CPU's bf16 patch convolutions are wrong (torch oneDNN bug); "
                    "training in fp32"
                )
        else:
            mode = "off"
    if mode == "off":
        return None, False
    if mode == "bf16" and device.type == "cpu" and not cpu_bf16_patch_conv_ok():
        logger.warning(
            "amp=bf16 on a CPU whose bf16 patch convolutions are wrong (torch oneDNN bug): "
            "ViT encoders (Sparsh, T3) will compute garbage; use amp='off'"
        )
    return (torch.bfloat16 if mode == "bf16" else torch.float16), mode == "fp16"


def shard_generator(seed: int, step: int, shard: int) -> torch.Generator:
    """The generator of a micro-batch's random augmentation: a pure function of its position."""
    mixed = (seed * 1_000_003 + step * 7_919 + shard * 104_729) % (2**63 - 1)
    return torch.Generator().manual_seed(mixed)


# --------------------------------------------------------------------------- metric sinks


class _Sinks:
    """``metrics.jsonl`` + ``logging`` (+ TensorBoard / W&B when asked for), rank 0 only."""

    def __init__(self, run: RunConfig, output_dir: Path, settings: dict[str, Any]) -> None:
        self.path = output_dir / METRICS_FILE
        self.tb: Any = None
        self.wandb: Any = None
        if "tensorboard" in run.loggers:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as err:
                raise ImportError(
                    "loggers: tensorboard needs the extra: pip install 'tactile-zoo[tensorboard]'"
                ) from err
            self.tb = SummaryWriter(str(output_dir / "tensorboard"))
        if "wandb" in run.loggers:
            try:
                import wandb
            except ImportError as err:
                raise ImportError(
                    "loggers: wandb needs the extra: pip install 'tactile-zoo[wandb]'"
                ) from err
            self.wandb = wandb.init(
                project=run.wandb_project, dir=str(output_dir), config=settings, resume="allow"
            )

    def write(self, rows: list[dict[str, float]]) -> None:
        with self.path.open("a") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
        for row in rows:
            step = int(row["step"])
            if self.tb is not None:
                for k, v in row.items():
                    if k != "step":
                        self.tb.add_scalar(k, v, step)
            if self.wandb is not None:
                self.wandb.log({k: v for k, v in row.items() if k != "step"}, step=step)
        last = rows[-1]
        logger.info(
            "step %d: %s",
            int(last["step"]),
            " ".join(f"{k} {v:.5g}" for k, v in last.items() if k != "step"),
        )

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
        if self.wandb is not None:
            self.wandb.finish()


# --------------------------------------------------------------------------- the loop


def _to_device(value: Any, device: torch.device) -> Any:
    if isinstance(value, torch.Tensor):
        return value.to(device, non_blocking=True)
    if isinstance(value, dict):
        return {k: _to_device(v, device) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_to_device(v, device) for v in value)
    return value


def _resume_source(run: RunConfig, output_dir: Path, ctx: distributed.DistContext) -> Path | None:
    if isinstance(run.resume, str):
        return Path(run.resume)
    if run.resume and ctx.is_main:
        resume_checkpoint(output_dir)  # finishes an interrupted checkpoint, warns of a fallback
    ctx.barrier()  # every rank then finds the same checkpoint
    latest = latest_checkpoint(output_dir)
    if latest is not None and not run.resume:
        raise ValueError(
            f"{output_dir} already holds checkpoints (latest {latest.name}); set resume: true to "
            "continue that run or choose another output_dir"
        )
    return latest


def fit(task: TrainingTask, run: RunConfig) -> FitResult:
    """Train ``task`` as ``run`` says; see the module docstring for the guarantees.

    Raises:
        ValueError: bad settings, or a resume whose result-changing settings differ.
        FloatingPointError: a non-finite loss (the message names the step).
    """
    if not isinstance(task, TrainingTask):
        raise TypeError(f"task must be a TrainingTask, got {type(task).__name__}")
    if not isinstance(run, RunConfig):
        raise TypeError(f"run must be a RunConfig, got {type(run).__name__}")
    # SIGTERM / SIGHUP take the Ctrl-C path (the resume checkpoint) for library callers too;
    # inside tactile-zoo's CLI this nests in the block every command already runs in.
    with terminate_as_interrupt():
        ctx = distributed.setup(run.device)
        try:
            # Holds what _fit changes on the task only while it trains (the live BatchNorm fold).
            with contextlib.ExitStack() as while_training:
                return _fit(task, run, ctx, while_training)
        finally:
            task.close()
            ctx.close()


def _fit(
    task: TrainingTask,
    run: RunConfig,
    ctx: distributed.DistContext,
    while_training: contextlib.ExitStack,
) -> FitResult:
    output_dir = Path(run.output_dir)
    batch_size = run.batch_size or task.default_batch_size
    shards = ctx.world_size * run.grad_accum
    if batch_size % shards:
        raise ValueError(
            f"batch_size {batch_size} must be divisible by world_size * grad_accum "
            f"({ctx.world_size} * {run.grad_accum} = {shards})"
        )
    resume_from = _resume_source(run, output_dir, ctx)
    export_dir = output_dir / EXPORT_DIR
    settings = {"task": task.name, "run": to_plain(run), "config": to_plain(task.config)}
    allowed = RunConfig.RESUMABLE + task.resumable_fields
    state = None
    if resume_from is not None:
        state = load_checkpoint(resume_from)
        # Refuse before building anything: a changed setting is a user error, not a crash.
        check_same_settings(json.loads(state["settings"]), settings, allowed, str(resume_from))
        if int(state["world_size"]) != ctx.world_size:
            raise ValueError(
                f"{resume_from} was written by {state['world_size']} processes, this run has "
                f"{ctx.world_size}; resume with the same number for an exact resume"
            )
        # At the final step without its export (killed while exporting) the run exports.
        done = int(state["step"])
        if done > run.steps or (done == run.steps and export_complete(export_dir)):
            raise ValueError(
                f"{resume_from} is at step {state['step']} and steps={run.steps}: nothing left "
                "to train (raise steps to continue)"
            )

    seed_everything(run.seed)
    task.setup(ctx, batch_size=batch_size, seed=run.seed)
    task.to(ctx.device)
    if run.channels_last:
        to_channels_last(task)
    folded = while_training.enter_context(folded_frozen_batchnorm(task, run.fold_frozen_bn))
    optimizer = build_adamw(task.param_groups(), **task.optimizer_defaults())
    params = [p for g in optimizer.param_groups for p in g["params"]]
    amp_dtype, needs_scaler = resolve_amp(run.amp, ctx.device)
    scaler = torch.amp.GradScaler(ctx.device.type, enabled=needs_scaler)
    clip = task.default_grad_clip if run.grad_clip is None else run.grad_clip

    # Dropout and other in-model noise differ per rank, as they would for different samples.
    seed_everything(run.seed + 7919 * ctx.rank)
    start = 0
    if state is not None:
        assert resume_from is not None
        try:
            task.load_training_state(state["task"], resume_from / CHECKPOINT_MODEL_DIR)
        except (CheckpointFormatError, FileNotFoundError) as err:
            raise TrainingStateError(
                f"the model of checkpoint {resume_from} cannot be loaded: {err}",
                resume_from,
                previous_checkpoint(resume_from),
            ) from err
        optimizer.load_state_dict(state["optimizer"])
        scaler.load_state_dict(state["scaler"])
        set_rng_state(state["rng"][ctx.rank], ctx.device)
        start = int(state["step"])
        if ctx.is_main:
            logger.info("resumed from %s at step %d", resume_from, start)
            if start == run.steps:
                logger.warning(
                    "%s is the final step %d but the run has no complete export (killed while "
                    "exporting); writing the export",
                    resume_from,
                    start,
                )

    model: torch.nn.Module = task
    if ctx.enabled:
        model = DistributedDataParallel(
            task,
            device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
            find_unused_parameters=task.find_unused_parameters,
            broadcast_buffers=False,
        )
    step_model = compile_model(model, ctx.device) if run.compile else model
    sampler = ShardedBatchSampler(
        task.step_sampler(),
        rank=ctx.rank,
        world_size=ctx.world_size,
        grad_accum=run.grad_accum,
        start_step=start,
        end_step=run.steps,
    )
    loader = DataLoader(
        task.dataset(),
        batch_sampler=sampler,
        num_workers=run.num_workers,
        pin_memory=ctx.device.type == "cuda",
        # A private generator: creating the iterator must not consume the global RNG, whose
        # state is part of the exact-resume contract.
        generator=torch.Generator().manual_seed(run.seed),
    )
    sinks = None
    if ctx.is_main:
        output_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(output_dir / RUN_CONFIG_FILE, json.dumps(settings, indent=2) + "\n")
        truncate_metrics(output_dir, start)
        sinks = _Sinks(run, output_dir, settings)
        logger.info(
            "training %s: steps %d..%d, global batch %d (%d process(es) x %d micro-batch(es)), "
            "device %s, amp %s, channels_last %s, %d frozen BatchNorms folded, compile %s, "
            "%.2fM trainable parameters",
            task.describe(),
            start + 1,
            run.steps,
            batch_size,
            ctx.world_size,
            run.grad_accum,
            ctx.device,
            amp_dtype or "off",
            run.channels_last,
            folded,
            run.compile,
            sum(p.numel() for p in params) / 1e6,
        )

    losses: list[float] = []
    history: list[dict[str, float]] = []
    validation: dict[int, dict[str, float]] = {}
    pending: list[tuple[int, torch.Tensor, list[str]]] = []
    extra: dict[int, dict[str, float]] = {}

    def flush() -> None:
        if not pending:
            return
        keys = pending[0][2]
        stacked = torch.stack([t for _, t, _ in pending]).to(torch.float64)
        values = (ctx.all_reduce_sum(stacked) / ctx.world_size).tolist()
        rows = []
        for (step, _, _), row_values in zip(pending, values, strict=True):
            row = {"step": step, **dict(zip(keys, row_values, strict=True)), **extra.pop(step, {})}
            if not math.isfinite(row["loss"]):
                latest = latest_checkpoint(output_dir)
                raise FloatingPointError(
                    f"non-finite training loss at step {step} ({row}); the run stopped. "
                    f"Latest checkpoint: {latest or 'none'}. Lower the learning rate, enable "
                    "gradient clipping or check the data."
                )
            rows.append(row)
        pending.clear()
        losses.extend(r["loss"] for r in rows)
        history.extend(rows)
        if sinks is not None:
            sinks.write(rows)

    saved = [start if resume_from is not None else -1]  # the step whose checkpoint exists

    def checkpoint(step: int) -> None:
        flush()
        rng = ctx.all_gather_object(rng_state(ctx.device))
        if ctx.is_main:
            payload = {
                "step": step,
                "task": task.training_state(),
                "optimizer": optimizer.state_dict(),
                "scaler": scaler.state_dict(),
                "rng": rng,
                "world_size": ctx.world_size,
                "settings": json.dumps(settings),
            }
            save_checkpoint(output_dir, step, payload, task.export, keep=run.keep_checkpoints)
        saved[0] = step
        ctx.barrier()

    progress = tqdm(
        total=run.steps,
        initial=start,
        desc=f"train {task.name}",
        unit="step",
        disable=not (ctx.is_main and sys.stderr.isatty()),
        dynamic_ncols=True,
    )
    autocast = (
        torch.autocast(ctx.device.type, dtype=amp_dtype)
        if amp_dtype is not None
        else contextlib.nullcontext()
    )
    completed = start
    task.train()
    batches = iter(loader)
    window = time.perf_counter()
    try:
        for step in range(start, run.steps):
            task.begin_step(step)
            optimizer.zero_grad(set_to_none=True)
            totals: dict[str, torch.Tensor] = {}
            for micro in range(run.grad_accum):
                shard_index = ctx.rank * run.grad_accum + micro
                batch = task.preprocess(next(batches), shard_generator(run.seed, step, shard_index))
                batch = _to_device(batch, ctx.device)
                last_micro = micro == run.grad_accum - 1
                sync = (
                    model.no_sync()
                    if isinstance(model, DistributedDataParallel) and not last_micro
                    else contextlib.nullcontext()
                )
                with sync:
                    with autocast:
                        loss, logs = step_model(batch)
                    scaler.scale(loss.float() / run.grad_accum).backward()
                for k, v in {"loss": loss, **logs}.items():
                    v = v.detach().float().reshape(())
                    totals[k] = totals.get(k, 0.0) + v / run.grad_accum
            task.end_step()
            if clip:
                scaler.unscale_(optimizer)
                grad_norm = torch.nn.utils.clip_grad_norm_(params, clip)
            else:
                grad_norm = torch.zeros(())
            scaler.step(optimizer)
            scaler.update()
            completed = step + 1
            task.after_step(completed)
            now = time.perf_counter()
            row = {
                **totals,
                "grad_norm": grad_norm.detach().float().reshape(()).to(ctx.device),
                "lr": torch.tensor(optimizer.param_groups[0]["lr"], device=ctx.device),
                "steps_per_s": torch.tensor(1.0 / max(now - window, 1e-9), device=ctx.device),
            }
            window = now
            keys = list(row)
            pending.append((completed, torch.stack([row[k].to(ctx.device) for k in keys]), keys))
            progress.update(1)
            final = completed == run.steps
            if run.val_every and completed % run.val_every == 0 or final:
                metrics = task.validate()
                if metrics is not None:
                    validation[completed] = metrics
                    extra[completed] = metrics
            if completed % run.log_every == 0 or final:
                flush()
                if history:
                    progress.set_postfix(loss=f"{history[-1]['loss']:.4f}")
            if run.checkpoint_every and (completed % run.checkpoint_every == 0 or final):
                checkpoint(completed)
    except KeyboardInterrupt:
        progress.close()
        # Not when the last step is already saved: re-writing it gains nothing.
        if not ctx.enabled and run.checkpoint_every and completed > start and saved[0] != completed:
            pending[:] = [p for p in pending if p[0] <= completed]
            checkpoint(completed)
        logger.error(
            "interrupted after step %d; latest checkpoint: %s. Resume by running the same "
            "command (or fit) on the same output_dir.",
            completed,
            latest_checkpoint(output_dir) or "none",
        )
        raise
    finally:
        progress.close()
        if sinks is not None:
            sinks.close()

    if ctx.is_main:
        write_export(export_dir, task.export)
        logger.info("exported %s to %s", task.name, export_dir)
    ctx.barrier()
    return FitResult(
        losses=losses,
        history=history,
        validation=validation,
        start_step=start,
        steps=completed,
        output_dir=output_dir,
        export_dir=export_dir,
        rank=ctx.rank,
    )
