"""The ACT policy (Action Chunking with Transformers) over visuo-tactile observation tokens.

Data flow of one forward (``B`` batch, ``N`` observation tokens, ``D = dim_model``, ``k`` chunk)::

    observation.* --ObservationEncoder--> tokens (B, N, D), positions (1, N, D)
    training only, CVAE encoder: [CLS, proj(state), proj(a_1..a_k)] + fixed 1-D sine table,
        key padding mask from action_is_pad --> CLS --> (mu, logvar) (B, latent); z = mu + sigma eps
        (inference: z = 0)
    transformer encoder over [proj(z), proj(state), tokens] (B, 2 + N, D); learned 1-D positions
        for the first two, the observation encoder's own positions for the rest
    transformer decoder: zeros (B, k, D) with learned query positions, cross-attending to the
        encoder output --> final LayerNorm --> Linear(D, A) --> normalised actions (B, k, A)

The transformer layers are in :mod:`.layers`, the deployment copy in :mod:`.deploy`, raw
observations in :mod:`.preprocess`. State and actions are normalised per dimension with dataset
statistics stored as buffers, so a saved policy folder is deployable as is.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from ..constants import ACTION_KEY, ACTION_PAD_KEY, CAMERA_PREFIX, STATE_KEY, TACTILE_PREFIX
from ..data.actions import resolve_delta_dims, to_absolute
from ..hub import CheckpointFormatError, PretrainedMixin, to_jsonable
from ..hub.config_check import check_fields
from ..layers.pos_embed import sine_1d
from ..observation import ObservationEncoder
from ..registry import build_from_config, get_build_config, register_factory
from ..validation import (
    check_finite,
    check_flags,
    check_float,
    check_positive_int,
    check_tensor,
    check_vector_batch,
)
from .config import ACTConfig
from .deploy import deployment_copy
from .ensemble import TemporalEnsembler
from .fast_path import DefaultPath, FastPathMixin, ReferenceCheck
from .layers import MultiHeadAttention as MultiHeadAttention  # re-exported, its former home
from .layers import TransformerDecoder, TransformerEncoder
from .normalization import checked_stats
from .preprocess import ObservationPreprocessor, PreprocessorConfig, is_raw_observation

logger = logging.getLogger(__name__)

KIND = "act_policy"


class ACTPolicy(FastPathMixin, PretrainedMixin, nn.Module):
    """ACT over the tokens of an :class:`~tactile_zoo.ObservationEncoder`.

    Args:
        config: Architecture and inference settings (copied; the policy owns its copy).
        obs_encoder: Built with :func:`tactile_zoo.build`; its ``dim`` must equal
            ``config.dim_model``.
        action_dim: ``A``, size of one action (e.g. 8: 7 joint targets + gripper).
        state_dim: ``S``, size of ``observation.state``.
        preprocessor: Settings of :attr:`preprocessor`, the raw-observation path (tactile colour
            order, blank frames per background); saved with the policy.

    Batch keys (LeRobot names): the observation encoder's inputs
    (``observation.images.<camera>`` ``(B, 3, H, W)`` in [0, 1], ``observation.tactile.<sensor>``
    model-ready ``(B, C, H', W')``, ``observation.gripper_closed`` ``(B,)`` bool),
    ``observation.state`` ``(B, S)``; for training also ``action`` ``(B, k, A)`` and
    ``action_is_pad`` ``(B, k)`` bool. A default-collated batch of
    :class:`tactile_zoo.data.EpisodeDataset` items works as is. State and actions are given in
    dataset units; the policy normalises them with the statistics from :meth:`set_normalization`.
    ``action`` is in ``config.action_mode``; inference returns absolute targets.

    Call ``policy.eval()`` before a rollout and :meth:`reset` at every episode start;
    :meth:`select_action` never switches modes itself. In eval mode predictions run on the
    deployment path (:mod:`tactile_zoo.act.fast_path`: a cached copy with frozen BatchNorms
    folded and channels-last weights, rebuilt when the weights change, checked against the plain
    path on its first observation); set ``policy.fast_inference = False`` for the plain path.
    """

    # Buffers (register_buffer in __init__): normalisation statistics in dataset units and the
    # VAE encoder's position table (with use_vae).
    state_mean: torch.Tensor  # (S,)
    state_std: torch.Tensor  # (S,)
    action_mean: torch.Tensor  # (A,)
    action_std: torch.Tensor  # (A,)
    normalization_set: torch.Tensor  # () bool
    vae_pos: torch.Tensor  # (1, k + 2, D)
    # Set on fused_for_inference copies only (read with getattr).
    _inference_only: bool

    def __init__(
        self,
        config: ACTConfig,
        obs_encoder: ObservationEncoder,
        action_dim: int,
        state_dim: int,
        *,
        preprocessor: PreprocessorConfig | None = None,
    ) -> None:
        super().__init__()
        self._default_path = DefaultPath()
        #: Serve eval-mode predictions from the checked deployment copy (not saved).
        self.fast_inference = True
        if not isinstance(config, ACTConfig):
            raise TypeError(f"config must be an ACTConfig, got {type(config).__name__}")
        if not isinstance(obs_encoder, ObservationEncoder):
            raise TypeError(
                "obs_encoder must be an ObservationEncoder (from tactile_zoo.build), got "
                f"{type(obs_encoder).__name__}"
            )
        check_positive_int(action_dim, "ACTPolicy: action_dim")
        check_positive_int(state_dim, "ACTPolicy: state_dim")
        if obs_encoder.dim != config.dim_model:
            raise ValueError(
                f"ACTPolicy: the observation encoder emits dim={obs_encoder.dim} tokens but "
                f"config.dim_model={config.dim_model}; build it with dim={config.dim_model}"
            )
        self.config = dataclasses.replace(config)
        self.action_dim = action_dim
        self.state_dim = state_dim
        #: Leading action entries predicted relative to the state (0: absolute actions).
        self.delta_dims = (
            resolve_delta_dims(config.delta_dims, action_dim, state_dim)
            if config.action_mode == "delta"
            else 0
        )
        self.obs_encoder = obs_encoder
        #: Raw observation -> model-ready batch of one, exactly as the training dataset serves it.
        self.preprocessor = ObservationPreprocessor(obs_encoder, self.config, preprocessor)
        d, k = config.dim_model, config.chunk_size

        if config.use_vae:
            self.vae_encoder = TransformerEncoder(config, config.n_vae_encoder_layers)
            self.vae_cls_embed = nn.Parameter(torch.randn(1, 1, d))
            self.vae_state_proj = nn.Linear(state_dim, d)
            self.vae_action_proj = nn.Linear(action_dim, d)
            self.vae_latent_proj = nn.Linear(d, 2 * config.latent_dim)
            # Fixed table for [CLS, state, a_1..a_k]; rebuilt, not stored.
            self.register_buffer("vae_pos", sine_1d(k + 2, d)[None], persistent=False)

        self.encoder = TransformerEncoder(config, config.n_encoder_layers)
        self.decoder = TransformerDecoder(config)
        self.latent_proj = nn.Linear(config.latent_dim, d)
        self.state_proj = nn.Linear(state_dim, d)
        # Learned positions of the [latent, state] tokens and the decoder queries
        # (nn.Embedding's N(0, 1) initialisation, as in ACT).
        self.pos_1d = nn.Parameter(torch.randn(2, d))
        self.query_pos = nn.Parameter(torch.randn(k, d))
        self.action_head = nn.Linear(d, action_dim)
        for p in (*self.encoder.parameters(), *self.decoder.parameters()):
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("normalization_set", torch.tensor(False))

        self.ensembler = (
            TemporalEnsembler(config.temporal_ensemble_coeff, k)
            if config.temporal_ensemble_coeff is not None
            else None
        )
        self._queue: torch.Tensor | None = None
        self._queue_index = 0
        self._inference_cache: dict[tuple[Any, ...], torch.Tensor] = {}
        self._warned: set[str] = set()
        # Set on copies from fused_for_inference(dtype=...): autocast dtype of the encoder part.
        self._low_precision: torch.dtype | None = None

    def set_normalization(self, stats: Mapping[str, Mapping[str, torch.Tensor]]) -> None:
        """Store per-dimension statistics for state and action normalisation.

        Args:
            stats: ``{"observation.state": {"mean", "std"}, "action": {"mean", "std"}}`` with
                ``(S,)`` and ``(A,)`` tensors (or array-likes), as returned by
                ``EpisodeDataset.stats()``. Standard deviations are floored at
                ``config.std_floor``.

        Raises:
            KeyError: a key is missing. ValueError: wrong shape or non-finite values.
        """
        checked = checked_stats(
            stats, {STATE_KEY: self.state_dim, ACTION_KEY: self.action_dim}, self.config.std_floor
        )
        with torch.no_grad():
            for (mean, std), (mean_buf, std_buf) in zip(
                checked.values(),
                ((self.state_mean, self.state_std), (self.action_mean, self.action_std)),
                strict=True,
            ):
                mean_buf.copy_(mean)
                std_buf.copy_(std)
            self.normalization_set.fill_(True)

    def _check_batch(self, batch: object, *, training: bool) -> torch.Tensor:
        """Validate ``batch``; return the state as ``(B, S)`` in the buffers' dtype."""
        if not isinstance(batch, Mapping):
            raise TypeError(f"batch must be a mapping of tensors, got {type(batch).__name__}")
        image_keys = [
            k for k in self.obs_encoder.input_keys if k.startswith((CAMERA_PREFIX, TACTILE_PREFIX))
        ]
        required = [*self.obs_encoder.input_keys, STATE_KEY]
        if training:
            required += [ACTION_KEY, ACTION_PAD_KEY]
        missing = [k for k in required if k not in batch]
        if missing:
            raise KeyError(
                f"batch is missing {missing}; the policy reads {required}, got {sorted(batch)}"
            )
        first = self.config.input_shapes is None  # its sizes become the contract, saved with it
        shapes = dict(self.config.input_shapes or {})
        for key in image_keys:
            x = check_tensor(batch[key], key)
            if first:
                if x.dim() != 4:
                    raise ValueError(
                        f"{key}: expected a 4-D image batch (B, C, H, W), got shape "
                        f"{tuple(x.shape)}"
                    )
                shapes[key] = (x.shape[1], x.shape[2], x.shape[3])
            expected = shapes.get(key)
            if expected is None:
                raise ValueError(
                    f"{key}: the policy was configured with input shapes for {sorted(shapes)} only"
                )
            if x.dim() != 4 or tuple(x.shape[1:]) != expected:
                raise ValueError(
                    f"{key}: expected shape (B, {', '.join(map(str, expected))}) (the size the "
                    f"policy was trained on), got {tuple(x.shape)}"
                )
        b = batch[image_keys[0]].shape[0]
        state = check_vector_batch(batch[STATE_KEY], STATE_KEY, dim=self.state_dim, batch=b)
        if first:
            self.config.input_shapes = shapes
        return state.to(self.state_mean.dtype)

    def _check_targets(
        self, batch: Mapping[str, torch.Tensor], b: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        k, a = self.config.chunk_size, self.action_dim
        action = check_tensor(batch[ACTION_KEY], ACTION_KEY)
        if action.shape != (b, k, a):
            raise ValueError(
                f"{ACTION_KEY}: expected shape ({b}, {k}, {a}) = (B, chunk_size, action_dim), "
                f"got {tuple(action.shape)}"
            )
        check_float(action, ACTION_KEY)
        check_finite(action, ACTION_KEY)
        pad = check_tensor(batch[ACTION_PAD_KEY], ACTION_PAD_KEY)
        if pad.shape != (b, k):
            raise ValueError(
                f"{ACTION_PAD_KEY}: expected shape ({b}, {k}) = (B, chunk_size), got "
                f"{tuple(pad.shape)}"
            )
        pad = check_flags(pad.reshape(-1), ACTION_PAD_KEY, batch=b * k).view(b, k)
        return action.to(self.action_mean.dtype), pad

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            logger.warning(message)

    def _encoder_inputs(
        self, latent_token: torch.Tensor, state_n: torch.Tensor, obs: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``[latent, state, observation tokens]`` ``(B, 2 + N, D)`` and positions
        ``(1, 2 + N, D)``."""
        tokens, obs_pos = self.obs_encoder(obs)
        state_token = self.state_proj(state_n)[:, None]
        dtype = tokens.dtype
        x = torch.cat((latent_token.to(dtype), state_token.to(dtype), tokens), dim=1)
        pos = self._cached(
            ("enc_pos", obs_pos.data_ptr(), obs_pos.shape, self.pos_1d._version, dtype),
            lambda: torch.cat((self.pos_1d[None].to(dtype), obs_pos.to(dtype)), dim=1),
            replace=True,
        )
        return x, pos

    def _decoder_queries(self, b: int, like: torch.Tensor) -> torch.Tensor:
        """Zeros ``(B, k, D)``: ACT's decoder inputs (the queries carry only positions)."""
        shape = (b, self.config.chunk_size, self.config.dim_model)
        return self._cached(
            ("queries", shape, like.dtype, like.device), lambda: like.new_zeros(shape)
        )

    def _cached(
        self, key: tuple[Any, ...], make: Callable[[], torch.Tensor], *, replace: bool = False
    ) -> torch.Tensor:
        """``make()``, kept under ``key`` in inference mode; ``replace`` first drops the entries
        of the same kind (``key[0]``)."""
        if not torch.is_inference_mode_enabled():
            return make()
        value = self._inference_cache.get(key)
        if value is None:
            value = make()
            if replace:
                self._inference_cache = {
                    k: v for k, v in self._inference_cache.items() if k[0] != key[0]
                }
            self._inference_cache[key] = value
        return value

    def _latent(
        self, state_n: torch.Tensor, action_n: torch.Tensor | None, pad: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Latent token ``(B, 1, D)`` and the posterior's ``(mu, logvar)`` ``(B, latent)``."""
        b = state_n.shape[0]
        if action_n is None or pad is None:
            # z = 0, so proj(z) is exactly the bias.
            return self.latent_proj.bias.expand(b, 1, -1), None, None
        cls = self.vae_cls_embed.expand(b, -1, -1)
        x = torch.cat(
            (cls, self.vae_state_proj(state_n)[:, None], self.vae_action_proj(action_n)), dim=1
        )
        mask = torch.cat((pad.new_zeros(b, 2), pad), dim=1)
        out = self.vae_encoder(x, self.vae_pos, mask)[:, 0]
        mu, logvar = self.vae_latent_proj(out).float().chunk(2, dim=-1)
        z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
        return self.latent_proj(z)[:, None], mu, logvar

    def _run(
        self,
        batch: Mapping[str, torch.Tensor],
        state: torch.Tensor,
        action_n: torch.Tensor | None = None,
        pad: torch.Tensor | None = None,
        *,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, list[torch.Tensor]]:
        """Normalised action chunk ``(B, k, A)``, ``mu``/``logvar`` and cross-attention maps."""
        state_n = (state - self.state_mean) / self.state_std
        low, device = self._low_precision, state.device.type
        plain = contextlib.nullcontext()
        with plain if low is None else torch.autocast(device, dtype=low):
            latent_token, mu, logvar = self._latent(state_n, action_n, pad)
            x, pos = self._encoder_inputs(latent_token, state_n, batch)
            memory = self.encoder(x, pos)
        if low is not None:
            # The decoder and head (a few % of the FLOPs) regress the chunk in fp32, which
            # halves the deviation from fp32 actions.
            memory, pos = memory.float(), pos.float()
        with plain if low is None else torch.autocast(device, enabled=False):
            queries = self._decoder_queries(memory.shape[0], memory)
            query_pos = self.query_pos[None].to(memory.dtype)
            out, weights = self.decoder(queries, memory, query_pos, pos, need_weights=need_weights)
            return self.action_head(out), mu, logvar, weights

    def forward(
        self, batch: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Training / validation loss.

        ``loss = L1 + kl_weight * KL``. L1 is taken between normalised predicted and target
        actions over the non-padded entries only: the sum over valid entries divided by the
        number of valid entries (valid steps times ``A``), LeRobot's current reduction (the
        original ACT divided by all entries, which dilutes batches with padding). KL is that of
        the CVAE posterior against N(0, I): summed over latent dimensions, averaged over the
        batch. The CVAE encoder runs only in training mode with ``use_vae``; otherwise
        ``z = 0`` and ``kl = 0`` (LeRobot's validation behaviour).

        Returns:
            ``(loss, {"l1": ..., "kl": ...})``: scalar tensors, the logged parts detached.
        """
        self._refuse_if_inference_only("forward")
        state = self._check_batch(batch, training=True)
        b = state.shape[0]
        action, pad = self._check_targets(batch, b)
        if not bool(self.normalization_set):
            self._warn_once(
                "stats",
                "ACTPolicy.forward: no normalisation statistics set; training on raw units "
                "(call policy.set_normalization(dataset.stats()))",
            )
        action_n = (action - self.action_mean) / self.action_std
        use_vae = self.config.use_vae and self.training
        pred, mu, logvar, _ = self._run(
            batch, state, action_n if use_vae else None, pad if use_vae else None
        )
        valid = (~pad)[..., None].to(pred.dtype)
        l1 = ((pred.float() - action_n).abs() * valid).sum() / (
            valid.sum() * self.action_dim
        ).clamp_min(1)
        if mu is not None and logvar is not None:
            kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
        else:
            kl = l1.new_zeros(())
        loss = l1 + self.config.kl_weight * kl
        return loss, {"l1": l1.detach(), "kl": kl.detach()}

    @torch.inference_mode()
    def predict_action_chunk(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, chunk_size, A)`` absolute targets in dataset units for a model-ready batch
        (z = 0); in ``"delta"`` mode the predicted chunk plus the batch's state."""
        state = self._check_batch(batch, training=False)
        if self.training:
            self._warn_once(
                "train_mode",
                "ACTPolicy is in training mode during inference (dropout active); call "
                "policy.eval() before rollouts",
            )
        if self.training or not self.fast_inference:
            pred = self._run(batch, state)[0]
        else:  # the cached deployment copy (its own check for fused_for_inference copies)
            pred = self._default_path.predict(self, batch, state)
        chunk = pred.to(self.action_std.dtype) * self.action_std + self.action_mean
        return to_absolute(chunk, state, self.delta_dims) if self.delta_dims else chunk

    @torch.inference_mode()
    def select_action(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """``(B, A)`` absolute action for this control step, in dataset units.

        ``batch`` is model-ready or one raw observation (uint8 ``(H, W, 3)`` camera frames tell
        it apart), which :attr:`preprocessor` maps at every step (its tactile streams must see
        every frame) and gives ``(1, A)``. With ``temporal_ensemble_coeff`` set, a chunk is
        predicted at every step and folded into the :class:`TemporalEnsembler`; otherwise a
        chunk every ``n_action_steps`` steps, its first ``n_action_steps`` actions in turn.
        """
        if is_raw_observation(batch, CAMERA_PREFIX + self.obs_encoder.cameras[0]):
            batch = self.preprocessor(batch, device=self.state_mean.device)
        if self.ensembler is not None:
            return self.ensembler.update(self.predict_action_chunk(batch))
        if self._queue is None or self._queue_index >= self._queue.shape[1]:
            self._queue = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._queue_index = 0
        action = self._queue[:, self._queue_index].clone()
        self._queue_index += 1
        return action

    def reset(self) -> None:
        """Start a new episode: clear the ensembler / action queue and the preprocessor's
        tactile streams (add the new episode's blank frames to it next)."""
        self.preprocessor.reset()
        if self.ensembler is not None:
            self.ensembler.reset()
        self._queue = None
        self._queue_index = 0

    def fused_for_inference(
        self, *, channels_last: bool = True, dtype: torch.dtype | None = None
    ) -> ACTPolicy:
        """A deployment copy: frozen BatchNorms folded into their convolutions, convolution
        weights in ``channels_last`` (oneDNN's fast layout on CPU), eval mode.

        Eval-mode predictions already run such an fp32 copy (:mod:`.fast_path`); call this
        for explicit low precision.

        Args:
            channels_last: Store 4-D weights channels-last.
            dtype: ``torch.bfloat16`` (or ``torch.float16``) for the opt-in low-precision path:
                the copy keeps its convolution / linear / attention weights of the observation
                encoder and transformer encoder in ``dtype`` (cast once, not at every step as
                a plain autocast would) and runs that part under ``torch.autocast``; the
                decoder and action head stay fp32. ``None`` keeps fp32 everywhere.

        The copy checks its first chunk against this policy's plain fp32 path (tolerance
        ``fast_path.SELF_CHECK_TOLERANCE``: 1e-3 normalised units fp32, 1e-2 bf16 / fp16);
        beyond it, it logs a WARNING and serves a plain fp32 snapshot of this policy. It is for
        :meth:`select_action` / :meth:`predict_action_chunk` only (:meth:`forward` and
        :meth:`save_pretrained` refuse: its state dict is not the saved format).
        """
        fused = deployment_copy(self, channels_last=channels_last, dtype=dtype)
        fused._default_path = ReferenceCheck(self, dtype or torch.float32)
        return fused

    def _refuse_if_inference_only(self, what: str) -> None:
        if getattr(self, "_inference_only", False):
            raise RuntimeError(
                f"ACTPolicy.{what}: this is an inference copy from fused_for_inference() (its "
                "BatchNorms are folded into the convolutions); call it on the original policy"
            )

    def param_groups(
        self,
        lr: float | None = None,
        backbone_lr: float | None = None,
        weight_decay: float | None = None,
    ) -> list[dict[str, Any]]:
        """Parameter groups for ``torch.optim.AdamW``.

        The backbone group holds the camera ResNet and the tactile encoder when it trains with
        the policy; frozen tactile encoders have ``requires_grad=False`` and appear in no
        group. Everything else (transformer, projections, fusion) is in the ``"policy"`` group.
        Defaults come from the config (``lr``, ``backbone_lr``, ``weight_decay``); weight decay
        applies to both groups, as in LeRobot.
        """
        lr = self.config.lr if lr is None else lr
        backbone_lr = self.config.backbone_lr if backbone_lr is None else backbone_lr
        weight_decay = self.config.weight_decay if weight_decay is None else weight_decay
        backbone_ids = {id(p) for p in self.obs_encoder.camera_encoder.parameters()}
        tactile = self.obs_encoder.tactile_encoder
        if tactile is not None and not self.obs_encoder.tactile_frozen:
            backbone_ids |= {id(p) for p in cast(nn.Module, tactile).parameters()}
        backbone: list[nn.Parameter] = []
        rest: list[nn.Parameter] = []
        for p in self.parameters():
            if p.requires_grad:
                (backbone if id(p) in backbone_ids else rest).append(p)
        groups = (("policy", rest, lr), ("backbone", backbone, backbone_lr))
        return [
            {"name": name, "params": params, "lr": group_lr, "weight_decay": weight_decay}
            for name, params, group_lr in groups
            if params
        ]

    @torch.no_grad()
    def attention_mass(self, batch: Mapping[str, torch.Tensor]) -> dict[str, float]:
        """Share of the decoder's cross-attention falling on each input group.

        Groups: ``"latent"``, ``"state"``, ``"camera.<name>"`` per camera and
        ``"tactile.<name>"`` per tactile sensor (from ``obs_encoder.token_groups``). The
        attention probabilities are averaged over batch, heads, queries and decoder layers, then
        summed within each group; the shares add up to 1. Runs in eval mode (z = 0, no
        dropout) and restores the previous mode.
        """
        was_training = self.training
        self.eval()
        try:
            state = self._check_batch(batch, training=False)
            _, _, _, weights = self._run(batch, state, need_weights=True)
        finally:
            self.train(was_training)
        per_token = torch.stack([w.mean(dim=(0, 1, 2)) for w in weights]).mean(0)
        groups = {"latent": slice(0, 1), "state": slice(1, 2)}
        for name, sl in self.obs_encoder.token_groups.items():
            groups[name] = slice(sl.start + 2, sl.stop + 2)
        return {name: float(per_token[sl].sum()) for name, sl in groups.items()}

    def build_config(self) -> dict[str, Any]:
        """What ``config.json`` stores: kind ``act_policy``, the ACTConfig, the dims, the
        observation encoder's build config and the preprocessor's settings."""
        return {
            "kind": KIND,
            "name": "act",
            "kwargs": {
                "config": to_jsonable(self.config.to_dict()),
                "action_dim": self.action_dim,
                "state_dim": self.state_dim,
                "obs_encoder": get_build_config(self.obs_encoder),
                "preprocessor": self.preprocessor.config.to_dict(),
            },
        }

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` (see :meth:`build_config`) and ``model.safetensors``
        (all weights, normalisation statistics included) to ``directory``."""
        self._refuse_if_inference_only("save_pretrained")
        self._tz_build_config = self.build_config()
        return super().save_pretrained(directory)

    @classmethod
    def from_lerobot(
        cls,
        path_or_repo_id: str | Path,
        *,
        revision: str | None = None,
        cache_dir: str | None = None,
    ) -> ACTPolicy:
        """A vision-only policy from a LeRobot 0.4.4 ACT folder or hub repository (weights and
        processor statistics; same raw observation -> same action chunk). Mapping and refusals:
        :mod:`tactile_zoo.act.lerobot`."""
        from .lerobot import read_lerobot_act

        checkpoint = read_lerobot_act(path_or_repo_id, revision=revision, cache_dir=cache_dir)
        policy = cls(checkpoint.config, checkpoint.build_obs_encoder(), **checkpoint.dims)
        checkpoint.load_into(policy)
        return policy

    def to_lerobot(self, directory: str | Path) -> Path:
        """Write this vision-only policy as a LeRobot 0.4.4 ACT folder (``config.json``,
        ``model.safetensors``, processors with the statistics); see :mod:`tactile_zoo.act.lerobot`."""
        from .lerobot import write_lerobot_act

        self._refuse_if_inference_only("to_lerobot")
        return write_lerobot_act(self, directory)


def _from_config(name: str, kwargs: dict[str, Any]) -> ACTPolicy:
    del name
    # config.json is data from a file: each field is checked against its declared type here,
    # so "action_dim": "eight" is named as such rather than failing inside int().
    missing = [k for k in ("config", "obs_encoder", "action_dim", "state_dim") if k not in kwargs]
    if missing:
        raise CheckpointFormatError(f"act_policy config: kwargs has no {missing}")
    check_fields(_SavedPolicy, kwargs, "kwargs")
    config = ACTConfig.from_dict(dict(kwargs["config"]))
    obs_cfg = dict(kwargs["obs_encoder"])
    if obs_cfg.get("kind") == "observation_encoder":
        # Every weight, the fusion's included, is in the policy's safetensors; a fusion checkpoint
        # path from training time need not exist where the policy is deployed.
        obs_kwargs = obs_cfg["kwargs"] = dict(obs_cfg["kwargs"])
        obs_kwargs["fusion_kwargs"] = dict(obs_kwargs.get("fusion_kwargs") or {})
        obs_kwargs["fusion_kwargs"].pop("checkpoint", None)
    elif obs_cfg.get("kind") != "class":  # "class": an ObservationEncoder built by hand
        raise ValueError(
            f"act_policy config: obs_encoder must be an observation_encoder, got {obs_cfg}"
        )
    obs_encoder = build_from_config(obs_cfg)
    if not isinstance(obs_encoder, ObservationEncoder):
        raise ValueError(f"act_policy config: obs_encoder builds a {type(obs_encoder)}")
    return ACTPolicy(
        config,
        obs_encoder,
        action_dim=kwargs["action_dim"],
        state_dim=kwargs["state_dim"],
        # Folders saved before the preprocessor existed get its defaults.
        preprocessor=PreprocessorConfig(**dict(kwargs.get("preprocessor") or {})),
    )


@dataclasses.dataclass
class _SavedPolicy:
    """The ``kwargs`` of an ``act_policy`` config.json and their JSON types."""

    config: ACTConfig
    obs_encoder: dict[str, Any]
    action_dim: int
    state_dim: int
    preprocessor: PreprocessorConfig | None = None


register_factory(KIND, _from_config)
