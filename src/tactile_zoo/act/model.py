"""The ACT network (Action Chunking with Transformers) over visuo-tactile observation tokens.

:class:`ACT` is a plain ``nn.Module``: :meth:`ACT.forward` is the training loss and
:meth:`ACT.predict_normalized_chunk` the normalised action chunk for a model-ready batch. What a
robot needs around it (raw observations in, absolute targets out, the action queue, temporal
ensembling, the deployment copy) is :class:`~tactile_zoo.act.ACTPolicy`'s.

Data flow of one forward (``B`` batch, ``N`` observation tokens, ``D = dim_model``, ``k`` chunk)::

    observation.* --ObservationEncoder--> tokens (B, N, D), positions (1, N, D)
    training only, CVAE encoder: [CLS, proj(state), proj(a_1..a_k)] + fixed 1-D sine table,
        key padding mask from action_is_pad --> CLS --> (mu, logvar) (B, latent); z = mu + sigma eps
        (inference: z = 0)
    transformer encoder over [proj(z), proj(state), tokens] (B, 2 + N, D); learned 1-D positions
        for the first two, the observation encoder's own positions for the rest
    transformer decoder: zeros (B, k, D) with learned query positions, cross-attending to the
        encoder output --> final LayerNorm --> Linear(D, A) --> normalised actions (B, k, A)

The transformer layers are in :mod:`.layers`. State and actions are normalised per dimension
with dataset statistics stored as buffers, so a saved policy folder is deployable as is.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import nn

from ..constants import ACTION_KEY, ACTION_PAD_KEY, CAMERA_PREFIX, STATE_KEY, TACTILE_PREFIX
from ..data.actions import delta_entries
from ..layers.pos_embed import sine_1d
from ..observation import ObservationEncoder
from ..validation import (
    check_finite,
    check_flags,
    check_float,
    check_positive_int,
    check_tensor,
    check_vector_batch,
)
from .config import ACTConfig
from .layers import TransformerDecoder, TransformerEncoder
from .normalization import checked_stats, normalize

logger = logging.getLogger(__name__)


class ACT(nn.Module):
    """ACT over the tokens of an :class:`~tactile_zoo.ObservationEncoder`.

    Args:
        config: Architecture and inference settings (copied; the model owns its copy).
        obs_encoder: Built with :func:`tactile_zoo.build`; its ``dim`` must equal
            ``config.dim_model``.
        action_dim: ``A``, size of one action (e.g. 8: 7 joint targets + gripper).
        state_dim: ``S``, size of ``observation.state``.

    Batch keys (LeRobot names): the observation encoder's inputs
    (``observation.images.<camera>`` ``(B, 3, H, W)`` in [0, 1], ``observation.tactile.<sensor>``
    model-ready ``(B, C, H', W')``, ``observation.gripper_closed`` ``(B,)`` bool),
    ``observation.state`` ``(B, S)``; for training also ``action`` ``(B, k, A)`` and
    ``action_is_pad`` ``(B, k)`` bool. A default-collated batch of
    :class:`tactile_zoo.data.EpisodeDataset` items works as is. State and actions are given in
    dataset units; the model normalises them with the statistics from :meth:`set_normalization`.
    ``action`` is in ``config.action_mode``.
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
    ) -> None:
        super().__init__()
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
        self.delta_dims = delta_entries(
            config.action_mode, config.delta_dims, action_dim, state_dim
        )
        self.obs_encoder = obs_encoder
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
        state_n = normalize(state, self.state_mean, self.state_std)
        return self._run_normalized(batch, state_n, action_n, pad, need_weights=need_weights)

    def _run_normalized(
        self,
        batch: Mapping[str, torch.Tensor],
        state_n: torch.Tensor,
        action_n: torch.Tensor | None = None,
        pad: torch.Tensor | None = None,
        *,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, list[torch.Tensor]]:
        """:meth:`_run` from the normalised state: the network the deployment export traces."""
        low, device = self._low_precision, state_n.device.type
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
        action_n = normalize(action, self.action_mean, self.action_std)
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
    def predict_normalized_chunk(
        self, batch: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The plain path: ``(normalised chunk (B, k, A), state (B, S))`` for a model-ready batch
        (z = 0, whatever the mode)."""
        state = self._check_batch(batch, training=False)
        return self._run(batch, state)[0], state

    def cross_attention(self, batch: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        """The decoder's cross-attention probabilities, one ``(B, heads, k, 2 + N)`` map per
        layer, over ``[latent, state, observation tokens]`` (z = 0, the current mode's dropout)."""
        state = self._check_batch(batch, training=False)
        return self._run(batch, state, need_weights=True)[3]

    def _refuse_if_inference_only(self, what: str) -> None:
        if getattr(self, "_inference_only", False):
            raise RuntimeError(
                f"ACTPolicy.{what}: this is an inference copy from fused_for_inference() (its "
                "BatchNorms are folded into the convolutions); call it on the original policy"
            )
