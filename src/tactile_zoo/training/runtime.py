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
import json
import logging
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from ..config_files import to_plain
from ..constants import CHECKPOINT_MODEL_DIR, EXPORT_DIR, RUN_CONFIG_FILE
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
from .sinks import MetricSinks
from .speed import (
    build_adamw,
    compile_model,
    cpu_bf16_narrow_conv_ok,
    folded_frozen_batchnorm,
    guarded_narrow_convs,
    resolve_amp,
    to_channels_last,
)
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


def shard_generator(seed: int, step: int, shard: int) -> torch.Generator:
    """The generator of a micro-batch's random augmentation: a pure function of its position."""
    mixed = (seed * 1_000_003 + step * 7_919 + shard * 104_729) % (2**63 - 1)
    return torch.Generator().manual_seed(mixed)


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
            # Holds what the run changes on the task only while it trains (the live BatchNorm
            # fold).
            with contextlib.ExitStack() as while_training:
                return _Run(task, run, ctx).fit(while_training)
        finally:
            task.close()
            ctx.close()


class _Run:
    """One call of :func:`fit`, in named phases: :meth:`restore` (read and check the
    checkpoint), :meth:`build` (models, optimiser, precision), :meth:`load_state`, :meth:`data`
    (the sharded loader), :meth:`open_outputs`, then :meth:`step` per step with :meth:`flush`
    (metrics) and :meth:`checkpoint`, and :meth:`finish` (the export).

    The order of the phases is part of the exact-resume contract: every RNG draw (seeding, the
    task's setup, the loader) happens at the same point in a straight and a resumed run.
    """

    def __init__(self, task: TrainingTask, run: RunConfig, ctx: distributed.DistContext) -> None:
        self.task, self.run, self.ctx = task, run, ctx
        self.output_dir = Path(run.output_dir)
        self.export_dir = self.output_dir / EXPORT_DIR
        self.batch_size = run.batch_size or task.default_batch_size
        shards = ctx.world_size * run.grad_accum
        if self.batch_size % shards:
            raise ValueError(
                f"batch_size {self.batch_size} must be divisible by world_size * grad_accum "
                f"({ctx.world_size} * {run.grad_accum} = {shards})"
            )
        self.settings = {"task": task.name, "run": to_plain(run), "config": to_plain(task.config)}
        self.resume_from: Path | None = None
        self.state: dict[str, Any] | None = None
        self.start = 0
        self.completed = 0
        self.saved = -1  # the step whose checkpoint exists
        self.sinks: MetricSinks | None = None
        self.losses: list[float] = []
        self.history: list[dict[str, float]] = []
        self.validation: dict[int, dict[str, float]] = {}
        # Rows of completed steps not yet reduced across ranks and written (see flush).
        self.pending: list[tuple[int, torch.Tensor, list[str]]] = []
        self.extra: dict[int, dict[str, float]] = {}

    def fit(self, while_training: contextlib.ExitStack) -> FitResult:
        self.restore()
        folded = self.build(while_training)
        self.load_state()
        loader = self.data()
        self.open_outputs(folded)
        self.train_steps(loader)
        return self.finish()

    # ------------------------------------------------------------------ phases before the loop

    def restore(self) -> None:
        """Find the checkpoint to resume and refuse it before building anything: a changed
        setting, another world size or nothing left to train is a user error, not a crash."""
        run, ctx = self.run, self.ctx
        self.resume_from = _resume_source(run, self.output_dir, ctx)
        if self.resume_from is None:
            return
        state = self.state = load_checkpoint(self.resume_from)
        allowed = RunConfig.RESUMABLE + self.task.resumable_fields
        check_same_settings(
            json.loads(state["settings"]), self.settings, allowed, str(self.resume_from)
        )
        if int(state["world_size"]) != ctx.world_size:
            raise ValueError(
                f"{self.resume_from} was written by {state['world_size']} processes, this run "
                f"has {ctx.world_size}; resume with the same number for an exact resume"
            )
        # At the final step without its export (killed while exporting) the run exports.
        done = int(state["step"])
        if done > run.steps or (done == run.steps and export_complete(self.export_dir)):
            raise ValueError(
                f"{self.resume_from} is at step {state['step']} and steps={run.steps}: nothing "
                "left to train (raise steps to continue)"
            )

    def build(self, while_training: contextlib.ExitStack) -> int:
        """Seed, set up the task on its device, the optimiser and the precision; returns how
        many frozen BatchNorms were folded."""
        task, run, ctx = self.task, self.run, self.ctx
        seed_everything(run.seed)
        task.setup(ctx, batch_size=self.batch_size, seed=run.seed)
        task.to(ctx.device)
        if run.channels_last:
            to_channels_last(task)
        folded = while_training.enter_context(folded_frozen_batchnorm(task, run.fold_frozen_bn))
        self.amp_dtype, needs_scaler = resolve_amp(run.amp, ctx.device)
        cpu_bf16 = ctx.device.type == "cpu" and self.amp_dtype == torch.bfloat16
        while_training.enter_context(
            guarded_narrow_convs(task, cpu_bf16 and not cpu_bf16_narrow_conv_ok())
        )
        self.optimizer = build_adamw(task.param_groups(), **task.optimizer_defaults())
        self._record_initial_lr()
        self.params = [p for g in self.optimizer.param_groups for p in g["params"]]
        self.scaler = torch.amp.GradScaler(ctx.device.type, enabled=needs_scaler)
        self.clip = task.default_grad_clip if run.grad_clip is None else run.grad_clip
        # Dropout and other in-model noise differ per rank, as they would for different samples.
        seed_everything(run.seed + 7919 * ctx.rank)
        return folded

    def _record_initial_lr(self) -> None:
        # The schedule scales each group's own rate (ACT's backbone and head rates differ).
        for group in self.optimizer.param_groups:
            group.setdefault("initial_lr", group["lr"])

    def load_state(self) -> None:
        """Restore the task, optimiser, scaler and this rank's RNG from the checkpoint."""
        if self.state is None or self.resume_from is None:
            return
        state, resume_from, ctx = self.state, self.resume_from, self.ctx
        try:
            self.task.load_training_state(state["task"], resume_from / CHECKPOINT_MODEL_DIR)
        except (CheckpointFormatError, FileNotFoundError) as err:
            raise TrainingStateError(
                f"the model of checkpoint {resume_from} cannot be loaded: {err}",
                resume_from,
                previous_checkpoint(resume_from),
            ) from err
        self.optimizer.load_state_dict(state["optimizer"])
        self._record_initial_lr()  # a checkpoint from before the schedules has none
        self.scaler.load_state_dict(state["scaler"])
        set_rng_state(state["rng"][ctx.rank], ctx.device)
        self.start = self.completed = self.saved = int(state["step"])
        if ctx.is_main:
            logger.info("resumed from %s at step %d", resume_from, self.start)
            if self.start == self.run.steps:
                logger.warning(
                    "%s is the final step %d but the run has no complete export (killed while "
                    "exporting); writing the export",
                    resume_from,
                    self.start,
                )

    def data(self) -> DataLoader[Any]:
        """Wrap the task for DDP / compile and build the loader of steps ``start..steps``."""
        task, run, ctx = self.task, self.run, self.ctx
        self.model: torch.nn.Module = task
        if ctx.enabled:
            self.model = DistributedDataParallel(
                task,
                device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
                find_unused_parameters=task.find_unused_parameters,
                broadcast_buffers=False,
            )
        self.step_model = compile_model(self.model, ctx.device) if run.compile else self.model
        sampler = ShardedBatchSampler(
            task.step_sampler(),
            rank=ctx.rank,
            world_size=ctx.world_size,
            grad_accum=run.grad_accum,
            start_step=self.start,
            end_step=run.steps,
        )
        return DataLoader(
            task.dataset(),
            batch_sampler=sampler,
            num_workers=run.num_workers,
            pin_memory=ctx.device.type == "cuda",
            # A private generator: creating the iterator must not consume the global RNG, whose
            # state is part of the exact-resume contract.
            generator=torch.Generator().manual_seed(run.seed),
        )

    def open_outputs(self, folded: int) -> None:
        """Rank 0: the run's config file, ``metrics.jsonl`` cut to the resumed step, the sinks."""
        task, run, ctx = self.task, self.run, self.ctx
        if not ctx.is_main:
            return
        self.output_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            self.output_dir / RUN_CONFIG_FILE, json.dumps(self.settings, indent=2) + "\n"
        )
        truncate_metrics(self.output_dir, self.start)
        self.sinks = MetricSinks(run, self.output_dir, self.settings)
        logger.info(
            "training %s: steps %d..%d, global batch %d (%d process(es) x %d micro-batch(es)), "
            "device %s, amp %s, channels_last %s, %d frozen BatchNorms folded, compile %s, "
            "%.2fM trainable parameters",
            task.describe(),
            self.start + 1,
            run.steps,
            self.batch_size,
            ctx.world_size,
            run.grad_accum,
            ctx.device,
            self.amp_dtype or "off",
            run.channels_last,
            folded,
            run.compile,
            sum(p.numel() for p in self.params) / 1e6,
        )

    # ------------------------------------------------------------------ the loop

    def train_steps(self, loader: DataLoader[Any]) -> None:
        """Steps ``start..steps``, each followed by :meth:`after_step`; Ctrl-C in a
        one-process run saves the last completed step first (:meth:`interrupted`)."""
        run, ctx = self.run, self.ctx
        progress = tqdm(
            total=run.steps,
            initial=self.start,
            desc=f"train {self.task.name}",
            unit="step",
            disable=not (ctx.is_main and sys.stderr.isatty()),
            dynamic_ncols=True,
        )
        self.task.train()
        batches = iter(loader)
        window = time.perf_counter()
        try:
            for step in range(self.start, run.steps):
                row = self.step(step, batches)
                now = time.perf_counter()
                row["steps_per_s"] = torch.tensor(1.0 / max(now - window, 1e-9), device=ctx.device)
                window = now
                self.after_step(row, progress)
        except KeyboardInterrupt:
            progress.close()
            self.interrupted()
            raise
        finally:
            progress.close()
            if self.sinks is not None:
                self.sinks.close()

    def step(self, step: int, batches: Iterator[Any]) -> dict[str, torch.Tensor]:
        """One optimiser step (``step`` 0-based) over ``grad_accum`` micro-batches; returns its
        metrics row (mean loss and logs, gradient norm, learning rate)."""
        task, run, ctx, model = self.task, self.run, self.ctx, self.model
        task.begin_step(step)
        factor = run.lr_factor(step)
        for group in self.optimizer.param_groups:
            group["lr"] = group["initial_lr"] * factor
        self.optimizer.zero_grad(set_to_none=True)
        autocast = (
            torch.autocast(ctx.device.type, dtype=self.amp_dtype)
            if self.amp_dtype is not None
            else contextlib.nullcontext()
        )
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
                    loss, logs = self.step_model(batch)
                self.scaler.scale(loss.float() / run.grad_accum).backward()
            for k, v in {"loss": loss, **logs}.items():
                v = v.detach().float().reshape(())
                totals[k] = totals.get(k, 0.0) + v / run.grad_accum
        task.end_step()
        if self.clip:
            self.scaler.unscale_(self.optimizer)
            grad_norm = torch.nn.utils.clip_grad_norm_(self.params, self.clip)
        else:
            grad_norm = torch.zeros(())
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.completed = step + 1
        task.after_step(self.completed)
        return {
            **totals,
            "grad_norm": grad_norm.detach().float().reshape(()).to(ctx.device),
            "lr": torch.tensor(self.optimizer.param_groups[0]["lr"], device=ctx.device),
        }

    def after_step(self, row: dict[str, torch.Tensor], progress: Any) -> None:
        """Queue the step's row; validate, flush and checkpoint when their intervals say."""
        run, completed = self.run, self.completed
        keys = list(row)
        stacked = torch.stack([row[k].to(self.ctx.device) for k in keys])
        self.pending.append((completed, stacked, keys))
        progress.update(1)
        final = completed == run.steps
        if run.val_every and completed % run.val_every == 0 or final:
            metrics = self.task.validate()
            if metrics is not None:
                self.validation[completed] = metrics
                self.extra[completed] = metrics
        if completed % run.log_every == 0 or final:
            self.flush()
            if self.history:
                progress.set_postfix(loss=f"{self.history[-1]['loss']:.4f}")
        if run.checkpoint_every and (completed % run.checkpoint_every == 0 or final):
            self.checkpoint(completed)

    def flush(self) -> None:
        """Reduce the pending rows across ranks (one collective), refuse a non-finite loss,
        append them to the history and the sinks."""
        if not self.pending:
            return
        ctx = self.ctx
        keys = self.pending[0][2]
        stacked = torch.stack([t for _, t, _ in self.pending]).to(torch.float64)
        values = (ctx.all_reduce_sum(stacked) / ctx.world_size).tolist()
        rows = []
        for (step, _, _), row_values in zip(self.pending, values, strict=True):
            row = {
                "step": step,
                **dict(zip(keys, row_values, strict=True)),
                **self.extra.pop(step, {}),
            }
            if not math.isfinite(row["loss"]):
                latest = latest_checkpoint(self.output_dir)
                raise FloatingPointError(
                    f"non-finite training loss at step {step} ({row}); the run stopped. "
                    f"Latest checkpoint: {latest or 'none'}. Lower the learning rate, enable "
                    "gradient clipping or check the data."
                )
            rows.append(row)
        self.pending.clear()
        self.losses.extend(r["loss"] for r in rows)
        self.history.extend(rows)
        if self.sinks is not None:
            self.sinks.write(rows)

    def checkpoint(self, step: int) -> None:
        """Flush, then save step ``step`` (rank 0) with every rank's RNG state."""
        self.flush()
        ctx = self.ctx
        rng = ctx.all_gather_object(rng_state(ctx.device))
        if ctx.is_main:
            payload = {
                "step": step,
                "task": self.task.training_state(),
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict(),
                "rng": rng,
                "world_size": ctx.world_size,
                "settings": json.dumps(self.settings),
            }
            save_checkpoint(
                self.output_dir, step, payload, self.task.export, keep=self.run.keep_checkpoints
            )
        self.saved = step
        ctx.barrier()

    def interrupted(self) -> None:
        """Ctrl-C: save the last completed step (one process, not yet saved), log the resume."""
        completed, run = self.completed, self.run
        # Not when the last step is already saved: re-writing it gains nothing.
        if (
            not self.ctx.enabled
            and run.checkpoint_every
            and completed > self.start
            and self.saved != completed
        ):
            self.pending[:] = [p for p in self.pending if p[0] <= completed]
            self.checkpoint(completed)
        logger.error(
            "interrupted after step %d; latest checkpoint: %s. Resume by running the same "
            "command (or fit) on the same output_dir.",
            completed,
            latest_checkpoint(self.output_dir) or "none",
        )

    def finish(self) -> FitResult:
        """Rank 0 writes the export; every rank returns the result."""
        if self.ctx.is_main:
            write_export(self.export_dir, self.task.export)
            logger.info("exported %s to %s", self.task.name, self.export_dir)
        self.ctx.barrier()
        return FitResult(
            losses=self.losses,
            history=self.history,
            validation=self.validation,
            start_step=self.start,
            steps=self.completed,
            output_dir=self.output_dir,
            export_dir=self.export_dir,
            rank=self.ctx.rank,
        )
