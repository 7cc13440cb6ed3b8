"""Task ``act``: train an :class:`~tactile_zoo.act.ACTPolicy` on episode files.

The policy is ``tactile_zoo.build(encoder, fusion, ...)`` + ACT, normalised with the training
episodes' statistics, optimised with AdamW over the policy's parameter groups (lr 1e-5,
backbone 1e-5, weight decay 1e-4 by default) and clipped at its ``grad_clip_norm``; held-out
episodes are validated every ``val_every`` steps. The export is the policy's
``save_pretrained`` folder (``ACTPolicy.from_pretrained(run / "export")``), which carries its
preprocessing (the episodes' tactile colour order and ``num_background_frames``) and action mode.
A tactile encoder frozen in the policy must hold loaded weights: setup refuses a random one
unless ``allow_random_frozen`` is set.

Data parallel: ACT's L1 is ``sum over valid entries / number of valid entries`` of the local
batch, so plain DDP averaging would weight each rank's padded windows differently from one
process. When the loss is the L1 alone (no CVAE or ``kl_weight = 0``) the local loss is scaled
by ``n_valid_rank * W / n_valid_global``, which makes the averaged gradient exactly that of the
global L1; with the CVAE the ranks' means are averaged as usual.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from ..act import ACTPolicy
from ..act.config import PreprocessorConfig
from ..constants import ACTION_PAD_KEY, WEIGHTS_NAME
from ..data.dataset import EpisodeDataset
from ..data.episode_reader import read_episode_info
from ..data.hdf5 import list_episodes
from ..data.samplers import EpochSampler, SubsetSampler
from ..hub import load_state_dict_strict
from ..observation import build, refuse_random_frozen
from ..transforms import for_encoder
from .act_config import ACTTaskConfig as ACTTaskConfig  # its home; imported from here too
from .distributed import DistContext
from .registry import register_task
from .task import TrainingTask


def split_episodes(
    paths: Sequence[Path], val_episodes: int | Sequence[int], seed: int
) -> tuple[list[Path], list[Path]]:
    """``(training, held-out)`` episode files: a seeded random count or explicit indices."""
    n = len(paths)
    if isinstance(val_episodes, int):
        if val_episodes >= n:
            raise ValueError(f"val_episodes={val_episodes} leaves no training episode out of {n}")
        gen = torch.Generator().manual_seed(seed)
        held = sorted(torch.randperm(n, generator=gen)[:val_episodes].tolist())
    else:
        held = sorted({int(i) for i in val_episodes})
        bad = [i for i in held if not 0 <= i < n]
        if bad:
            raise ValueError(f"val_episodes indices {bad} out of range for {n} episodes")
        if len(held) == n:
            raise ValueError("val_episodes holds out every episode; nothing is left to train on")
    return [p for i, p in enumerate(paths) if i not in held], [paths[i] for i in held]


def _dataset_kwargs(
    obs_encoder: Any,
    chunk_size: int,
    cameras: Sequence[str],
    sensors: Sequence[str],
    action_mode: str,
    delta_dims: Any,
    num_background_frames: int,
) -> dict[str, Any]:
    """The :class:`EpisodeDataset` settings that serve a policy's own inputs and targets: its
    cameras and sensors, its tactile encoder's pipeline and its action mode."""
    tactile = obs_encoder.tactile_encoder
    return {
        "chunk_size": chunk_size,
        "cameras": list(cameras),
        "tactile_sensors": list(sensors) if tactile is not None else None,
        "action_mode": action_mode,
        "delta_dims": delta_dims,
        "tactile_transform": None
        if tactile is None
        else functools.partial(for_encoder, tactile, num_background_frames=num_background_frames),
    }


def policy_dataset(policy: ACTPolicy, paths: Sequence[Path]) -> EpisodeDataset:
    """``paths`` as :func:`make_policy`'s datasets served them to ``policy`` in training (its
    cameras, sensors, tactile pipeline with its background frame count, and action mode): to
    probe or score a trained policy on the batches it learned from."""
    cfg = policy.config
    return EpisodeDataset(
        list(paths),
        **_dataset_kwargs(
            policy.obs_encoder,
            cfg.chunk_size,
            policy.cameras,
            policy.tactile_sensors,
            cfg.action_mode,
            cfg.delta_dims,
            policy.num_background_frames,
        ),
    )


def make_policy(
    config: ACTTaskConfig, train_paths: Sequence[Path], val_paths: Sequence[Path] = ()
) -> tuple[ACTPolicy, EpisodeDataset, EpisodeDataset | None]:
    """The policy of ``config`` and its training / validation datasets, whose tactile streams
    get that policy's encoder pipeline and whose actions its action mode."""
    if not train_paths:
        raise ValueError("make_policy needs at least one training episode")
    info = read_episode_info(train_paths[0])
    act, obs = dataclasses.replace(config.policy), config.observation
    cameras = list(obs.cameras) if obs.cameras is not None else list(info.cameras)
    sensors = list(obs.tactile_sensors) if obs.tactile_sensors is not None else list(info.tactile)
    obs_encoder = build(
        dataclasses.replace(obs, cameras=cameras, tactile_sensors=sensors, dim=act.dim_model),
        vision_pretrained=config.vision_pretrained,
        tactile_pretrained=config.tactile_pretrained,
        tactile_checkpoint=config.tactile_checkpoint,
        cache_dir=config.cache_dir,
    )
    common = _dataset_kwargs(
        obs_encoder,
        act.chunk_size,
        cameras,
        sensors,
        act.action_mode,
        act.delta_dims,
        config.num_background_frames,
    )
    train_ds = EpisodeDataset(list(train_paths), **common)
    val_ds = EpisodeDataset(list(val_paths), **common) if val_paths else None
    preprocessor = PreprocessorConfig(
        tactile_color_order=info.tactile_color_order,
        num_background_frames=config.num_background_frames,
    )
    policy = ACTPolicy(
        act,
        obs_encoder,
        action_dim=train_ds.action_dim,
        state_dim=train_ds.state_dim,
        preprocessor=preprocessor,
    )
    return policy, train_ds, val_ds


def act_param_groups(
    policy: ACTPolicy,
    lr: float | None = None,
    backbone_lr: float | None = None,
    weight_decay: float | None = None,
) -> list[dict[str, Any]]:
    """Parameter groups of ``policy`` for ``torch.optim.AdamW``.

    The backbone group holds the camera CNN and the tactile encoder when it trains with the
    policy; frozen tactile encoders have ``requires_grad=False`` and appear in no group.
    Everything else (transformer, projections, fusion) is in the ``"policy"`` group. Defaults
    come from ``policy.config`` (``lr``, ``backbone_lr``, ``weight_decay``); weight decay
    applies to both groups, as in LeRobot.
    """
    config, obs = policy.config, policy.obs_encoder
    lr = config.lr if lr is None else lr
    backbone_lr = config.backbone_lr if backbone_lr is None else backbone_lr
    weight_decay = config.weight_decay if weight_decay is None else weight_decay
    backbone_ids = {id(p) for p in obs.camera_encoder.parameters()}
    tactile = obs.tactile_encoder
    if tactile is not None and not obs.tactile_frozen:
        backbone_ids |= {id(p) for p in cast(nn.Module, tactile).parameters()}
    backbone: list[nn.Parameter] = []
    rest: list[nn.Parameter] = []
    for p in policy.parameters():
        if p.requires_grad:
            (backbone if id(p) in backbone_ids else rest).append(p)
    groups = (("policy", rest, lr), ("backbone", backbone, backbone_lr))
    return [
        {"name": name, "params": params, "lr": group_lr, "weight_decay": weight_decay}
        for name, params, group_lr in groups
        if params
    ]


@register_task("act")
class ACTTask(TrainingTask):
    """Task ``act`` (see the module docstring)."""

    config_class = ACTTaskConfig
    config: ACTTaskConfig

    def setup(self, ctx: DistContext, *, batch_size: int, seed: int) -> None:
        super().setup(ctx, batch_size=batch_size, seed=seed)
        paths = list_episodes(self.config.dataset)
        if not paths:
            raise ValueError(f"no episode files (*.hdf5) in {self.config.dataset}")
        train_paths, val_paths = split_episodes(paths, self.config.val_episodes, seed)
        self.policy, self.train_ds, self.val_ds = make_policy(self.config, train_paths, val_paths)
        obs = self.policy.obs_encoder
        refuse_random_frozen(
            self.name,
            self.config.observation.encoder,
            obs.tactile_encoder,
            frozen=obs.tactile_frozen,
            allow=self.config.allow_random_frozen,
        )
        skip = self.config.skip_start_frames
        self.train_windows = self.train_ds.window_indices(skip)
        self.val_windows = None if self.val_ds is None else self.val_ds.window_indices(skip)
        self.policy.set_normalization(self.train_ds.stats())
        act = self.policy.config
        self.find_unused_parameters = (
            not act.use_vae
            if self.config.ddp_find_unused_parameters is None
            else self.config.ddp_find_unused_parameters
        )

    @property
    def default_grad_clip(self) -> float | None:
        return self.policy.config.grad_clip_norm

    def describe(self) -> str:
        c = self.config.observation
        what = "vision-only" if c.encoder is None else f"{c.encoder}+{c.fusion}"
        val = 0 if self.val_ds is None else self.val_ds.num_episodes
        return (
            f"ACT {what}: {len(self.train_windows)} windows of {self.train_ds.num_episodes} "
            "episodes, "
            f"{val} held out"
        )

    def dataset(self) -> EpisodeDataset:
        return self.train_ds

    def step_sampler(self) -> EpochSampler | SubsetSampler:
        windows = self.train_windows
        sampler = EpochSampler(len(windows), self.batch_size, seed=self.seed)
        # Without a skip the windows are every index: the sampler as it always was.
        return (
            sampler
            if self.config.skip_start_frames == 0
            else SubsetSampler(sampler, windows.tolist())
        )

    def param_groups(self) -> list[dict[str, Any]]:
        return act_param_groups(self.policy)

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss, parts = self.policy(batch)
        act, ctx = self.policy.config, self.ctx
        if ctx is None or not ctx.enabled or (act.use_vae and act.kl_weight > 0):
            return loss, parts
        valid = (~batch[ACTION_PAD_KEY]).sum().to(torch.float64).reshape(1)
        total = ctx.all_reduce_sum(valid.clone())
        scale = (valid * ctx.world_size / total.clamp_min(1)).to(loss.dtype).squeeze(0)
        return loss * scale, parts

    @torch.no_grad()
    def validate(self) -> dict[str, float] | None:
        """Mean L1 (z = 0, eval mode) over evenly spaced held-out windows, all ranks together."""
        if self.val_ds is None or self.ctx is None:
            return None
        ctx, ds, windows = self.ctx, self.val_ds, self.val_windows
        assert windows is not None  # set with val_ds
        n = min(self.config.val_samples or len(windows), len(windows))
        picks = np.linspace(0, len(windows) - 1, n).round().astype(np.int64)
        indices = windows[picks].tolist()
        mine = indices[ctx.rank :: ctx.world_size]
        per_batch = max(1, self.batch_size // ctx.world_size)
        totals = torch.zeros(2, dtype=torch.float64, device=ctx.device)
        was_training = self.policy.training
        self.policy.eval()
        # Validation draws no random numbers from the training streams.
        with torch.random.fork_rng(devices=[ctx.device] if ctx.device.type == "cuda" else []):
            for batch in DataLoader(ds, batch_size=per_batch, sampler=mine):
                batch = {k: v.to(ctx.device) for k, v in batch.items()}
                loss, _ = self.policy(batch)
                valid = float((~batch[ACTION_PAD_KEY]).sum())
                totals[0] += float(loss) * valid
                totals[1] += valid
        self.policy.train(was_training)
        ctx.all_reduce_sum(totals)
        return {"val_loss": float(totals[0] / totals[1].clamp_min(1))}

    def export(self, directory: Path) -> None:
        self.policy.save_pretrained(directory)

    def training_state(self) -> dict[str, Any]:
        return {}  # the weights are the checkpoint's model/ folder

    def load_training_state(self, state: Mapping[str, Any], model_dir: Path) -> None:
        from ..hub import read_safetensors

        weights = read_safetensors(model_dir / WEIGHTS_NAME)
        load_state_dict_strict(self.policy, weights, source=str(model_dir))

    def close(self) -> None:
        for ds in (getattr(self, "train_ds", None), getattr(self, "val_ds", None)):
            if ds is not None:
                ds.close()
