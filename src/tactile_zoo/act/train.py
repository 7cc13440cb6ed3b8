"""Training ACT on episode files: one process, or data-parallel under ``torchrun``.

:func:`train` builds the observation encoder (:func:`tactile_zoo.build`) and an
:class:`~tactile_zoo.act.ACTPolicy`, normalises with the training episodes' statistics, and runs
AdamW (the policy's parameter groups: lr 1e-5, backbone 1e-5, weight decay 1e-4 by default) with
gradient clipping at 10, periodic validation on held-out episodes, metrics logging, tqdm progress
(only on a terminal) and checkpoints every ``checkpoint_every`` steps.

Exact resume: the batches are a pure function of ``(seed, step)`` (each epoch's permutation is
drawn from its own seeded generator, see :class:`StepBatchSampler`), and a checkpoint stores the
policy weights (``save_pretrained``), the optimizer state, the step and every RNG state of every
rank, so ``N`` straight steps and ``N/2`` steps + resume give the same loss sequence.

Distributed: under ``torchrun`` (``WORLD_SIZE > 1``) the policy is wrapped in
``DistributedDataParallel`` (gloo on CPU, nccl on GPU). ``batch_size`` is the global batch;
rank ``r`` takes items ``r, r + W, ...`` of each global batch (``DistributedSampler``-style), and
only rank 0 logs, writes metrics and checkpoints. With a deterministic loss (no CVAE, no
dropout) the result equals one process on the same global batch; see :func:`_ddp_loss` for how
the L1 normalisation is kept global.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import shutil
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from ..config_files import read_mapping_file
from ..data.dataset import EpisodeDataset
from ..data.hdf5 import list_episodes, read_episode_info
from ..hub import WEIGHTS_NAME, load_state_dict_strict
from ..observation import build
from .config import ACTConfig
from .policy import ACTPolicy

logger = logging.getLogger(__name__)

CHECKPOINTS = "checkpoints"
LATEST = "latest"
STATE_FILE = "training_state.pt"
POLICY_DIR = "policy"
METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "train_config.json"

# Fields that must not change between a run and its resumption, or the loss sequence would.
_RESUME_CRITICAL = (
    "dataset",
    "val_episodes",
    "encoder",
    "fusion",
    "cameras",
    "tactile_sensors",
    "encoder_kwargs",
    "fusion_kwargs",
    "policy",
    "batch_size",
    "seed",
    "num_background_frames",
)


@dataclass
class TrainConfig:
    """Everything :func:`train` needs; ``tactile-zoo train --config`` reads it from YAML/JSON.

    Attributes:
        dataset: Folder of episode files (``*.hdf5``).
        output_dir: Where checkpoints, ``metrics.jsonl`` and the final ``policy/`` go.
        encoder: Tactile encoder name, or ``None`` for the vision-only baseline.
        fusion: Fusion name (ignored without an encoder).
        cameras: Cameras to use (default: all in the episodes).
        tactile_sensors: Tactile sensors to use (default: all in the episodes).
        encoder_kwargs: Architecture overrides for the tactile encoder.
        fusion_kwargs: Extra fusion arguments.
        vision_pretrained: ImageNet initialisation of the camera ResNet-18 (the study: yes).
        tactile_pretrained: Load the tactile encoder's released weights.
        tactile_checkpoint: Or load the tactile encoder from this local checkpoint.
        cache_dir: Hugging Face cache for pretrained weights.
        policy: :class:`ACTConfig` fields (``chunk_size``, ``lr``, ``backbone_lr``,
            ``weight_decay``, ``grad_clip_norm``, ...); ``dim_model`` is also the encoder width.
        steps: Total optimizer steps.
        batch_size: Global batch size (divided evenly over the DDP ranks).
        num_workers: DataLoader workers per rank.
        val_episodes: Held-out episodes: a count (chosen with ``seed``) or explicit indices into
            the sorted episode list; 0 disables validation.
        val_every: Validate every this many steps (and at the end); 0 = only at the end.
        val_samples: Windows of the held-out episodes used for validation (evenly spaced).
        log_every: Log metrics every this many steps.
        checkpoint_every: Checkpoint every this many steps and at the end; 0 = never (only the
            final ``policy/`` is written, and the run cannot be resumed).
        keep_checkpoints: Most recent checkpoints kept on disk (older ones are deleted).
        num_background_frames: Blank frames averaged into each tactile background.
        seed: Seeds the initialisation, the batch order, dropout and the CVAE noise.
        device: ``"auto"`` (CUDA if available), ``"cpu"``, ``"cuda"``, ...
        resume: ``True`` continues from ``output_dir``'s latest checkpoint if there is one;
            a path resumes from that checkpoint folder.
        ddp_find_unused_parameters: Passed to DDP; ``None`` = ``not policy.use_vae`` (without
            the CVAE, ``z = 0`` and the latent projection's weight gets no gradient).
    """

    dataset: str
    output_dir: str
    encoder: str | None = None
    fusion: str = "concat"
    cameras: list[str] | None = None
    tactile_sensors: list[str] | None = None
    encoder_kwargs: dict[str, Any] = field(default_factory=dict)
    fusion_kwargs: dict[str, Any] = field(default_factory=dict)
    vision_pretrained: bool = True
    tactile_pretrained: bool = False
    tactile_checkpoint: str | None = None
    cache_dir: str | None = None
    policy: dict[str, Any] = field(default_factory=dict)
    steps: int = 100_000
    batch_size: int = 8
    num_workers: int = 0
    val_episodes: int | list[int] = 1
    val_every: int = 2000
    val_samples: int = 256
    log_every: int = 100
    checkpoint_every: int = 10_000
    keep_checkpoints: int = 2
    num_background_frames: int = 50
    seed: int = 0
    device: str = "auto"
    resume: bool | str = False
    ddp_find_unused_parameters: bool | None = None

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"TrainConfig.{name} must be a positive int, got {value!r}")
        for name in ("num_workers", "val_every", "val_samples", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.log_every <= 0 or self.keep_checkpoints <= 0:
            raise ValueError(
                "TrainConfig.log_every and keep_checkpoints must be positive, got "
                f"{self.log_every} and {self.keep_checkpoints}"
            )
        if isinstance(self.val_episodes, int) and self.val_episodes < 0:
            raise ValueError(f"TrainConfig.val_episodes must be >= 0, got {self.val_episodes}")
        # Fail on a bad policy override now, not after the data is indexed.
        self.act_config()

    def act_config(self) -> ACTConfig:
        """The :class:`ACTConfig` built from :attr:`policy`."""
        return ACTConfig.from_dict(dict(self.policy))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """Build from a mapping; unknown keys raise ``TypeError`` naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise TypeError(f"unknown TrainConfig fields {unknown}; known: {sorted(known)}")
        return cls(**dict(values))

    @classmethod
    def from_file(cls, path: str | Path) -> TrainConfig:
        """Read a ``.yaml``/``.yml`` or ``.json`` file holding the fields as a mapping."""
        values = read_mapping_file(path, "training config")
        try:
            return cls.from_dict(values)
        except TypeError as err:
            # A typo in a config file is a bad value, reported like the CLI's other input errors.
            raise ValueError(f"{path}: {err}") from err


@dataclass
class TrainResult:
    """What :func:`train` returns (on every rank).

    Attributes:
        losses: Global-batch training loss of each step run in this call, from ``start_step``.
        val_losses: Step -> validation loss (mean L1 over the validation windows, z = 0).
        start_step: First step run in this call (> 0 after a resume).
        steps: Total steps reached.
        output_dir: The run's folder.
        policy_dir: The final ``save_pretrained`` folder.
        rank: This process's rank (0 without DDP); only rank 0 wrote files.
    """

    losses: list[float]
    val_losses: dict[int, float]
    start_step: int
    steps: int
    output_dir: Path
    policy_dir: Path
    rank: int = 0


# --------------------------------------------------------------------------- sampling


class StepBatchSampler(Sampler[list[int]]):
    """This rank's share of the global batch of every step in ``[start_step, end_step)``.

    The items form an endless stream of epochs, epoch ``e`` being a permutation of the dataset
    drawn from a generator seeded with ``(seed, e)``; step ``s`` takes stream positions
    ``[s * B, (s + 1) * B)``, and rank ``r`` of ``W`` takes every ``W``-th of them starting at
    ``r``. The batches depend only on ``(seed, step)``, which makes resuming exact and the
    union over ranks equal to the single-process batch.
    """

    def __init__(
        self,
        num_items: int,
        global_batch: int,
        *,
        seed: int,
        start_step: int,
        end_step: int,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if num_items <= 0:
            raise ValueError(f"cannot sample batches from an empty dataset (num_items={num_items})")
        if global_batch % world_size:
            raise ValueError(
                f"batch_size {global_batch} must be divisible by the world size {world_size}"
            )
        self.num_items = num_items
        self.global_batch = global_batch
        self.seed = seed
        self.start_step = start_step
        self.end_step = end_step
        self.rank = rank
        self.world_size = world_size
        self._epoch = -1
        self._perm: list[int] = []

    def _permutation(self, epoch: int) -> list[int]:
        if epoch != self._epoch:
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            self._perm = torch.randperm(self.num_items, generator=gen).tolist()
            self._epoch = epoch
        return self._perm

    def global_indices(self, step: int) -> list[int]:
        """All ``batch_size`` item indices of step ``step`` (every rank's share)."""
        out: list[int] = []
        position = step * self.global_batch
        while len(out) < self.global_batch:
            epoch, offset = divmod(position, self.num_items)
            take = min(self.global_batch - len(out), self.num_items - offset)
            out.extend(self._permutation(epoch)[offset : offset + take])
            position += take
        return out

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start_step, self.end_step):
            yield self.global_indices(step)[self.rank :: self.world_size]

    def __len__(self) -> int:
        return max(0, self.end_step - self.start_step)


# --------------------------------------------------------------------------- distributed


@dataclass
class _Dist:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    owns_group: bool

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def _resolve_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    return device


def _setup_distributed(device_name: str) -> _Dist:
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if dist.is_available() and dist.is_initialized():
        world_size = dist.get_world_size()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = _resolve_device(device_name, local_rank)
    if world_size <= 1:
        return _Dist(0, 1, 0, device, owns_group=False)
    owns = False
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        owns = True
    return _Dist(dist.get_rank(), dist.get_world_size(), local_rank, device, owns_group=owns)


def _all_reduce_sum(values: torch.Tensor, d: _Dist) -> torch.Tensor:
    if d.enabled:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def _ddp_loss(
    loss: torch.Tensor, batch: Mapping[str, torch.Tensor], config: ACTConfig, d: _Dist
) -> torch.Tensor:
    """This rank's loss, scaled so that DDP's gradient average is the global-batch gradient.

    ACTPolicy's L1 is ``sum over valid entries / number of valid entries`` of the local batch,
    so plain DDP averaging would weight each rank's padded windows differently from one process
    on the whole batch. When the loss is the L1 alone (no CVAE or ``kl_weight = 0``), scaling it
    by ``n_valid_rank * W / n_valid_global`` makes the averaged gradient exactly that of the
    global L1. With the CVAE the KL term (a per-sample mean, already global under equal shards)
    cannot be separated from the returned loss, so the ranks' means are averaged as is (the
    usual DDP behaviour; it differs only when ranks hold different numbers of padded steps).
    """
    if not d.enabled or (config.use_vae and config.kl_weight > 0):
        return loss
    valid = (~batch["action_is_pad"]).sum().to(torch.float64).reshape(1)
    total = _all_reduce_sum(valid.clone(), d)
    return loss * (valid * d.world_size / total.clamp_min(1)).to(loss.dtype).squeeze(0)


# --------------------------------------------------------------------------- RNG state


def _rng_state(device: torch.device) -> dict[str, Any]:
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
        "numpy_meta": [int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": random.getstate(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: Mapping[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    pos, has_gauss, cached = state["numpy_meta"]
    np.random.set_state(
        ("MT19937", state["numpy_keys"].numpy().astype(np.uint32), pos, has_gauss, cached)
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


# --------------------------------------------------------------------------- checkpoints


def _checkpoint_dir(output_dir: Path, step: int) -> Path:
    return output_dir / CHECKPOINTS / f"step_{step:08d}"


def latest_checkpoint(output_dir: str | Path) -> Path | None:
    """The most recent complete checkpoint folder of a run, or ``None``."""
    pointer = Path(output_dir) / CHECKPOINTS / LATEST
    if not pointer.is_file():
        return None
    path = pointer.parent / pointer.read_text().strip()
    return path if (path / STATE_FILE).is_file() else None


def _save_checkpoint(
    output_dir: Path,
    step: int,
    policy: ACTPolicy,
    optimizer: torch.optim.Optimizer,
    rng_states: list[dict[str, Any]],
    config: TrainConfig,
) -> Path:
    final = _checkpoint_dir(output_dir, step)
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    policy.save_pretrained(tmp / POLICY_DIR)
    torch.save(
        {
            "step": step,
            "optimizer": optimizer.state_dict(),
            "rng": rng_states,
            "world_size": len(rng_states),
            "config": json.dumps(config.to_dict()),
        },
        tmp / STATE_FILE,
    )
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    pointer = output_dir / CHECKPOINTS / LATEST
    pointer_tmp = pointer.with_name(LATEST + ".tmp")
    pointer_tmp.write_text(final.name + "\n")
    os.replace(pointer_tmp, pointer)
    kept = sorted(
        p for p in (output_dir / CHECKPOINTS).glob("step_*") if p.is_dir() and p.suffix != ".tmp"
    )
    for old in kept[: -config.keep_checkpoints]:
        shutil.rmtree(old, ignore_errors=True)
    logger.info("step %d: checkpoint %s", step, final)
    return final


def _load_checkpoint(path: Path) -> dict[str, Any]:
    state = torch.load(path / STATE_FILE, map_location="cpu", weights_only=True)
    for key in ("step", "optimizer", "rng", "config"):
        if key not in state:
            raise ValueError(f"{path / STATE_FILE} is not a tactile_zoo training state: no {key!r}")
    return state


def _check_resume_config(saved_json: str, config: TrainConfig, path: Path) -> None:
    saved = json.loads(saved_json)
    current = config.to_dict()
    changed = [k for k in _RESUME_CRITICAL if saved.get(k) != current.get(k)]
    if changed:
        diffs = ", ".join(f"{k}: {saved.get(k)!r} -> {current.get(k)!r}" for k in changed)
        raise ValueError(
            f"cannot resume from {path}: these settings differ from the checkpointed run and "
            f"would change the result: {diffs}"
        )


# --------------------------------------------------------------------------- building


def _split_episodes(paths: list[Path], config: TrainConfig) -> tuple[list[Path], list[Path]]:
    n = len(paths)
    if isinstance(config.val_episodes, int):
        count = config.val_episodes
        if count >= n:
            raise ValueError(
                f"val_episodes={count} leaves no training episode out of {n} in {config.dataset}"
            )
        gen = torch.Generator().manual_seed(config.seed)
        held = sorted(torch.randperm(n, generator=gen)[:count].tolist())
    else:
        held = sorted(set(int(i) for i in config.val_episodes))
        bad = [i for i in held if not 0 <= i < n]
        if bad:
            raise ValueError(f"val_episodes indices {bad} out of range for {n} episodes")
        if len(held) == n:
            raise ValueError("val_episodes holds out every episode; nothing is left to train on")
    train = [p for i, p in enumerate(paths) if i not in held]
    return train, [paths[i] for i in held]


def build_policy(
    config: TrainConfig, train_paths: Sequence[Path], val_paths: Sequence[Path] = ()
) -> tuple[ACTPolicy, EpisodeDataset, EpisodeDataset | None]:
    """The policy :func:`train` trains (``tactile_zoo.build(...)`` + :class:`ACTPolicy`) and the
    training / validation datasets, whose tactile streams get that policy's encoder pipeline."""
    if not train_paths:
        raise ValueError("build_policy needs at least one training episode")
    info = read_episode_info(train_paths[0])
    cameras = list(config.cameras) if config.cameras is not None else list(info.cameras)
    sensors = (
        list(config.tactile_sensors) if config.tactile_sensors is not None else list(info.tactile)
    )
    act = config.act_config()
    obs_encoder = build(
        config.encoder,
        config.fusion,
        cameras=cameras,
        tactile_sensors=sensors,
        dim=act.dim_model,
        vision_pretrained=config.vision_pretrained,
        tactile_pretrained=config.tactile_pretrained,
        tactile_checkpoint=config.tactile_checkpoint,
        encoder_kwargs=config.encoder_kwargs,
        fusion_kwargs=config.fusion_kwargs,
        cache_dir=config.cache_dir,
    )
    common: dict[str, Any] = {
        "encoder": obs_encoder.tactile_encoder,
        "chunk_size": act.chunk_size,
        "cameras": cameras,
        "tactile_sensors": sensors if config.encoder is not None else None,
        "num_background_frames": config.num_background_frames,
    }
    train_ds = EpisodeDataset(list(train_paths), **common)
    val_ds = EpisodeDataset(list(val_paths), **common) if val_paths else None
    policy = ACTPolicy(
        act, obs_encoder, action_dim=train_ds.action_dim, state_dim=train_ds.state_dim
    )
    return policy, train_ds, val_ds


def _to_device(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def _validate(policy: ACTPolicy, val_ds: EpisodeDataset, config: TrainConfig, d: _Dist) -> float:
    """Mean L1 (z = 0, eval mode) over evenly spaced validation windows, all ranks together."""
    n = min(config.val_samples or len(val_ds), len(val_ds))
    indices = np.linspace(0, len(val_ds) - 1, n).round().astype(np.int64).tolist()
    mine = indices[d.rank :: d.world_size]
    per_batch = max(1, config.batch_size // d.world_size)
    totals = torch.zeros(2, dtype=torch.float64, device=d.device)
    was_training = policy.training
    policy.eval()
    # Validation draws no random numbers from the training streams.
    with torch.random.fork_rng(devices=[d.device] if d.device.type == "cuda" else []):
        loader = DataLoader(
            val_ds, batch_size=per_batch, sampler=mine, num_workers=config.num_workers
        )
        for batch in loader:
            batch = _to_device(batch, d.device)
            loss, _ = policy(batch)
            valid = float((~batch["action_is_pad"]).sum())
            totals[0] += float(loss) * valid
            totals[1] += valid
    policy.train(was_training)
    _all_reduce_sum(totals, d)
    return float(totals[0] / totals[1].clamp_min(1))


def _progress(total: int, initial: int, main: bool) -> tqdm:
    return tqdm(
        total=total,
        initial=initial,
        desc="train",
        unit="step",
        disable=not (main and sys.stderr.isatty()),
        dynamic_ncols=True,
    )


# --------------------------------------------------------------------------- training


def train(config: TrainConfig) -> TrainResult:
    """Train an ACT policy as configured; see the module docstring for the guarantees.

    Returns:
        A :class:`TrainResult`; the trained policy is saved to ``output_dir/policy``
        (load it with ``ACTPolicy.from_pretrained`` or ``tactile_zoo.from_pretrained``).

    Raises:
        ValueError: bad settings, an ``output_dir`` that already holds checkpoints without
            ``resume``, or a resume whose result-changing settings differ from the checkpoint.
    """
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    d = _setup_distributed(config.device)
    try:
        return _train(config, d)
    finally:
        if d.owns_group:
            dist.destroy_process_group()


def _train(config: TrainConfig, d: _Dist) -> TrainResult:
    output_dir = Path(config.output_dir)
    resume_from: Path | None = None
    if isinstance(config.resume, str):
        resume_from = Path(config.resume)
        if not (resume_from / STATE_FILE).is_file():
            raise FileNotFoundError(f"no {STATE_FILE} in the resume checkpoint {resume_from}")
    elif config.resume:
        resume_from = latest_checkpoint(output_dir)
        if resume_from is None and d.is_main:
            logger.info("resume requested but %s has no checkpoint: starting fresh", output_dir)
    elif latest_checkpoint(output_dir) is not None:
        raise ValueError(
            f"{output_dir} already holds checkpoints; pass resume=True to continue that run or "
            "choose another output_dir"
        )
    if config.batch_size % d.world_size:
        raise ValueError(
            f"batch_size {config.batch_size} must be divisible by the world size {d.world_size}"
        )

    paths = list_episodes(config.dataset)
    if not paths:
        raise ValueError(f"no episode files (*.hdf5) in {config.dataset}")
    train_paths, val_paths = _split_episodes(paths, config)
    _seed_everything(config.seed)
    policy, train_ds, val_ds = build_policy(config, train_paths, val_paths)
    policy.set_normalization(train_ds.stats())
    policy.to(d.device)
    act = policy.config
    # The fused kernel (CPU and CUDA) updates all tensors in one call; the default on CPU is a
    # Python loop over parameters, which costs more than a small policy's forward.
    optimizer = torch.optim.AdamW(policy.param_groups(), fused=True)
    params = [p for g in optimizer.param_groups for p in g["params"]]

    start_step = 0
    # Dropout and CVAE noise differ per rank, as they would for different samples.
    _seed_everything(config.seed + 7919 * d.rank)
    if resume_from is not None:
        state = _load_checkpoint(resume_from)
        _check_resume_config(state["config"], config, resume_from)
        if int(state.get("world_size", 1)) != d.world_size:
            raise ValueError(
                f"{resume_from} was written by {state.get('world_size')} processes, this run has "
                f"{d.world_size}; resume with the same number of processes for an exact resume"
            )
        weights = load_file(str(resume_from / POLICY_DIR / WEIGHTS_NAME), device="cpu")
        load_state_dict_strict(policy, weights, source=str(resume_from / POLICY_DIR))
        optimizer.load_state_dict(state["optimizer"])
        _set_rng_state(state["rng"][d.rank], d.device)
        start_step = int(state["step"])
        if d.is_main:
            logger.info("resumed from %s at step %d", resume_from, start_step)
    if start_step >= config.steps:
        raise ValueError(
            f"the checkpoint is at step {start_step}, steps={config.steps}: nothing left to train"
        )

    model: torch.nn.Module = policy
    if d.enabled:
        find_unused = (
            not act.use_vae
            if config.ddp_find_unused_parameters is None
            else config.ddp_find_unused_parameters
        )
        model = DistributedDataParallel(
            policy,
            device_ids=[d.device.index] if d.device.type == "cuda" else None,
            find_unused_parameters=find_unused,
        )

    sampler = StepBatchSampler(
        len(train_ds),
        config.batch_size,
        seed=config.seed,
        start_step=start_step,
        end_step=config.steps,
        rank=d.rank,
        world_size=d.world_size,
    )
    loader = DataLoader(
        train_ds,
        batch_sampler=sampler,
        num_workers=config.num_workers,
        pin_memory=d.device.type == "cuda",
        # A private generator: creating the iterator must not consume the global RNG, whose
        # state is part of the exact-resume contract.
        generator=torch.Generator().manual_seed(config.seed),
        persistent_workers=False,
    )
    if d.is_main:
        output_dir.mkdir(parents=True, exist_ok=True)
        (output_dir / CONFIG_FILE).write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        logger.info(
            "training %s for steps %d..%d: %d train windows (%d episodes), %d val episodes, "
            "global batch %d on %d process(es), device %s, %.2fM trainable parameters",
            "vision-only" if config.encoder is None else f"{config.encoder}+{config.fusion}",
            start_step,
            config.steps,
            len(train_ds),
            train_ds.num_episodes,
            0 if val_ds is None else val_ds.num_episodes,
            config.batch_size,
            d.world_size,
            d.device,
            sum(p.numel() for p in params) / 1e6,
        )

    losses: list[float] = []
    val_losses: dict[int, float] = {}
    pending: list[torch.Tensor] = []
    metrics_path = output_dir / METRICS_FILE
    window_start = time.perf_counter()
    progress = _progress(config.steps, start_step, d.is_main)
    policy.train()

    def flush(step: int, grad_norm: torch.Tensor, parts: dict[str, torch.Tensor]) -> None:
        nonlocal window_start
        stacked = torch.stack(pending).to(torch.float64)
        # The logged loss is the global-batch loss: the mean over ranks of the scaled losses.
        values = (_all_reduce_sum(stacked, d) / d.world_size).tolist()
        if not all(math.isfinite(v) for v in values):
            raise FloatingPointError(f"non-finite training loss by step {step}: {values}")
        losses.extend(values)
        elapsed = time.perf_counter() - window_start
        record = {
            "step": step,
            "loss": values[-1],
            "l1": float(parts["l1"]),
            "kl": float(parts["kl"]),
            "grad_norm": float(grad_norm),
            "lr": optimizer.param_groups[0]["lr"],
            "steps_per_s": len(values) / max(elapsed, 1e-9),
        }
        pending.clear()
        window_start = time.perf_counter()
        if d.is_main:
            logger.info(
                "step %d: loss %.5f l1 %.5f kl %.5f grad_norm %.3f (%.2f steps/s)",
                step,
                record["loss"],
                record["l1"],
                record["kl"],
                record["grad_norm"],
                record["steps_per_s"],
            )
            with metrics_path.open("a") as f:
                f.write(json.dumps(record) + "\n")
            progress.set_postfix(loss=f"{record['loss']:.4f}")

    step = start_step
    try:
        for step, batch in enumerate(loader, start=start_step + 1):
            batch = _to_device(batch, d.device)
            loss, parts = model(batch)
            scaled = _ddp_loss(loss, batch, act, d)
            optimizer.zero_grad(set_to_none=True)
            scaled.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, act.grad_clip_norm)
            optimizer.step()
            pending.append(scaled.detach())
            progress.update(1)
            last = step == config.steps
            if step % config.log_every == 0 or last:
                flush(step, grad_norm, parts)
            if val_ds is not None and ((config.val_every and step % config.val_every == 0) or last):
                val_losses[step] = _validate(policy, val_ds, config, d)
                if d.is_main:
                    logger.info("step %d: val_loss %.5f", step, val_losses[step])
                    with metrics_path.open("a") as f:
                        f.write(json.dumps({"step": step, "val_loss": val_losses[step]}) + "\n")
            if config.checkpoint_every and (step % config.checkpoint_every == 0 or last):
                rng = [_rng_state(d.device)]
                if d.enabled:
                    gathered: list[Any] = [None] * d.world_size
                    dist.all_gather_object(gathered, rng[0])
                    rng = gathered
                if d.is_main:
                    _save_checkpoint(output_dir, step, policy, optimizer, rng, config)
                if d.enabled:
                    dist.barrier()
    finally:
        progress.close()
        train_ds.close()
        if val_ds is not None:
            val_ds.close()

    policy_dir = output_dir / POLICY_DIR
    if d.is_main:
        policy.save_pretrained(policy_dir)
        logger.info("saved the trained policy to %s", policy_dir)
    if d.enabled:
        dist.barrier()
    return TrainResult(
        losses=losses,
        val_losses=val_losses,
        start_step=start_step,
        steps=step,
        output_dir=output_dir,
        policy_dir=policy_dir,
        rank=d.rank,
    )
