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

Positional embeddings are added to queries and keys, never to values (DETR / ACT). State and
actions are normalised per dimension with dataset statistics stored as buffers, so a saved policy
folder is deployable as is.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..constants import ACTION_KEY, ACTION_PAD_KEY, CAMERA_PREFIX, STATE_KEY, TACTILE_PREFIX
from ..hub import PretrainedMixin, to_jsonable
from ..observation import ObservationEncoder, build
from ..pos_embed import sine_1d
from ..registry import build_from_config, get_build_config, register_factory
from ..validation import check_finite, check_flags, check_tensor, check_vector_batch
from .config import ACTConfig
from .ensemble import TemporalEnsembler

logger = logging.getLogger(__name__)

KIND = "act_policy"


# --------------------------------------------------------------------------- transformer


class MultiHeadAttention(nn.Module):
    """Multi-head attention on batch-first tensors through ``F.scaled_dot_product_attention``.

    Parameters are laid out like ``nn.MultiheadAttention`` (``in_proj_weight (3D, D)``,
    ``in_proj_bias (3D,)``, ``out_proj``), so parameter counts and initialisation match ACT's.
    When the query and key inputs are the same tensor (self-attention, both ``x + pos``), their
    projections run as one matmul.

    ``forward(query (B, Nq, D), key (B, Nk, D), value (B, Nk, D), key_padding_mask (B, Nk) bool
    or None, True = ignore) -> (B, Nq, D)``.
    """

    def __init__(self, dim: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.dim = dim
        self.n_heads = n_heads
        self.head_dim = dim // n_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.n_heads, self.head_dim).transpose(1, 2)

    def _project(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        w, bias, d = self.in_proj_weight, self.in_proj_bias, self.dim
        if query is key:
            q, k = F.linear(query, w[: 2 * d], bias[: 2 * d]).chunk(2, dim=-1)
        else:
            q = F.linear(query, w[:d], bias[:d])
            k = F.linear(key, w[d : 2 * d], bias[d : 2 * d])
        v = F.linear(value, w[2 * d :], bias[2 * d :])
        return self._split(q), self._split(k), self._split(v)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:
        b, _, n, _ = x.shape
        return self.out_proj(x.transpose(1, 2).reshape(b, n, self.dim))

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        key_padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        q, k, v = self._project(query, key, value)
        mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self._merge(out)

    def forward_with_weights(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Explicit-softmax path for analysis: output ``(B, Nq, D)`` and attention probabilities
        ``(B, heads, Nq, Nk)``, no dropout."""
        q, k, v = self._project(query, key, value)
        scores = (q.float() @ k.float().transpose(-2, -1)) / math.sqrt(self.head_dim)
        probs = scores.softmax(dim=-1)
        return self._merge((probs @ v.float()).to(v.dtype)), probs


def _activation(name: str) -> Any:
    return F.relu if name == "relu" else F.gelu


class EncoderLayer(nn.Module):
    """Transformer encoder layer (post-norm by default), positions on queries and keys only.

    ``forward(x (B, N, D), pos (1 or B, N, D), key_padding_mask (B, N) or None) -> (B, N, D)``.
    """

    def __init__(self, config: ACTConfig) -> None:
        super().__init__()
        d = config.dim_model
        self.self_attn = MultiHeadAttention(d, config.n_heads, config.dropout)
        self.linear1 = nn.Linear(d, config.dim_feedforward)
        self.linear2 = nn.Linear(config.dim_feedforward, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(config.dropout)
        self.dropout1 = nn.Dropout(config.dropout)
        self.dropout2 = nn.Dropout(config.dropout)
        self.activation = _activation(config.feedforward_activation)
        self.pre_norm = config.pre_norm

    def forward(
        self, x: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        skip = x
        if self.pre_norm:
            x = self.norm1(x)
        qk = x + pos
        x = skip + self.dropout1(self.self_attn(qk, qk, x, key_padding_mask))
        if self.pre_norm:
            skip = x
            x = self.norm2(x)
        else:
            x = skip = self.norm1(x)
        x = skip + self.dropout2(self.linear2(self.dropout(self.activation(self.linear1(x)))))
        if not self.pre_norm:
            x = self.norm2(x)
        return x


class TransformerEncoder(nn.Module):
    """A stack of :class:`EncoderLayer`; a final LayerNorm only with pre-norm (as in ACT)."""

    def __init__(self, config: ACTConfig, num_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(config) for _ in range(num_layers))
        self.norm: nn.Module = nn.LayerNorm(config.dim_model) if config.pre_norm else nn.Identity()

    def forward(
        self, x: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, pos, key_padding_mask)
        return self.norm(x)


class DecoderLayer(nn.Module):
    """Transformer decoder layer: self-attention over the queries, cross-attention to the
    encoder output, feed-forward; positions on queries and keys only.

    ``forward(x (B, k, D), memory (B, N, D), query_pos (1, k, D), memory_pos (1, N, D))
    -> (B, k, D)``.
    """

    def __init__(self, config: ACTConfig) -> None:
        super().__init__()
        d = config.dim_model
        self.self_attn = MultiHeadAttention(d, config.n_heads, config.dropout)
        self.cross_attn = MultiHeadAttention(d, config.n_heads, config.dropout)
        self.linear1 = nn.Linear(d, config.dim_feedforward)
        self.linear2 = nn.Linear(config.dim_feedforward, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(config.dropout)
        self.dropout1 = nn.Dropout(config.dropout)
        self.dropout2 = nn.Dropout(config.dropout)
        self.dropout3 = nn.Dropout(config.dropout)
        self.activation = _activation(config.feedforward_activation)
        self.pre_norm = config.pre_norm

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        query_pos: torch.Tensor,
        memory_pos: torch.Tensor,
        *,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        skip = x
        if self.pre_norm:
            x = self.norm1(x)
        qk = x + query_pos
        x = skip + self.dropout1(self.self_attn(qk, qk, x))
        if self.pre_norm:
            skip = x
            x = self.norm2(x)
        else:
            x = skip = self.norm1(x)
        weights = None
        if need_weights:
            attn, weights = self.cross_attn.forward_with_weights(
                x + query_pos, memory + memory_pos, memory
            )
        else:
            attn = self.cross_attn(x + query_pos, memory + memory_pos, memory)
        x = skip + self.dropout2(attn)
        if self.pre_norm:
            skip = x
            x = self.norm3(x)
        else:
            x = skip = self.norm2(x)
        x = skip + self.dropout3(self.linear2(self.dropout(self.activation(self.linear1(x)))))
        if not self.pre_norm:
            x = self.norm3(x)
        return x, weights


class TransformerDecoder(nn.Module):
    """A stack of :class:`DecoderLayer` followed by a LayerNorm (always, as in ACT)."""

    def __init__(self, config: ACTConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(config) for _ in range(config.n_decoder_layers))
        self.norm = nn.LayerNorm(config.dim_model)

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        query_pos: torch.Tensor,
        memory_pos: torch.Tensor,
        *,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        weights = []
        for layer in self.layers:
            x, w = layer(x, memory, query_pos, memory_pos, need_weights=need_weights)
            if w is not None:
                weights.append(w)
        return self.norm(x), weights


# --------------------------------------------------------------------------- inference folding


def _frozen_bn_affine(bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Per-channel ``(scale, shift)`` of a BatchNorm that no longer learns statistics, or None.

    Covers torchvision's / timm's ``FrozenBatchNorm2d`` (buffers ``weight``, ``bias``,
    ``running_mean``, ``running_var``) and ``nn.BatchNorm2d`` in eval mode.
    """
    if isinstance(bn, nn.BatchNorm2d):
        if bn.training or bn.running_mean is None or bn.running_var is None:
            return None
        weight = bn.weight if bn.weight is not None else torch.ones_like(bn.running_var)
        bias = bn.bias if bn.bias is not None else torch.zeros_like(bn.running_mean)
    elif type(bn).__name__ == "FrozenBatchNorm2d" and hasattr(bn, "running_var"):
        weight, bias = bn.weight, bn.bias
    else:
        return None
    scale = weight * (bn.running_var + bn.eps).rsqrt()
    return scale, bias - bn.running_mean * scale


def _fused_conv(conv: nn.Conv2d, scale: torch.Tensor, shift: torch.Tensor) -> nn.Conv2d:
    fused = copy.deepcopy(conv)
    with torch.no_grad():
        fused.weight.mul_(scale.view(-1, 1, 1, 1).to(fused.weight.dtype))
        bias = shift if conv.bias is None else conv.bias * scale + shift
        fused.bias = nn.Parameter(bias.to(fused.weight.dtype).clone())
    return fused


def fold_frozen_batchnorm(module: nn.Module) -> int:
    """Fold every frozen BatchNorm that directly follows a convolution into that convolution.

    ``y = bn(conv(x))`` becomes ``y = conv'(x)`` with ``W' = W * s`` and ``b' = b * s + t``
    (``s = gamma / sqrt(var + eps)``, ``t = beta - mean * s``): one pass over each activation
    instead of three. Pairs are found structurally: attributes ``convN`` / ``bnN`` of one module
    (ResNet stems and blocks) and consecutive ``Conv2d, BatchNorm`` children of an
    ``nn.Sequential`` (downsample branches). The BatchNorm becomes ``nn.Identity``. Changes
    ``module`` in place (its state dict changes: use it for inference only); returns the number
    of folded pairs.
    """
    folded = 0
    for parent in list(module.modules()):
        children = dict(parent.named_children())
        pairs: list[tuple[str, str]] = []
        if isinstance(parent, nn.Sequential):
            names = list(children)
            pairs += list(zip(names, names[1:], strict=False))
        pairs += [
            (name, "bn" + name[4:])
            for name in children
            if name.startswith("conv") and "bn" + name[4:] in children
        ]
        for conv_name, bn_name in pairs:
            conv, bn = children[conv_name], children[bn_name]
            if not isinstance(conv, nn.Conv2d) or isinstance(bn, nn.Identity):
                continue
            affine = _frozen_bn_affine(bn)
            if affine is None or affine[0].numel() != conv.out_channels:
                continue
            setattr(parent, conv_name, _fused_conv(conv, *affine))
            setattr(parent, bn_name, nn.Identity())
            children[bn_name] = nn.Identity()
            folded += 1
    return folded


# --------------------------------------------------------------------------- policy


class ACTPolicy(PretrainedMixin, nn.Module):
    """ACT over the tokens of an :class:`~tactile_zoo.ObservationEncoder`.

    Args:
        config: Architecture and inference settings (copied; the policy owns its copy).
        obs_encoder: Built with :func:`tactile_zoo.build`; its ``dim`` must equal
            ``config.dim_model``.
        action_dim: ``A``, size of one action (e.g. 8: 7 joint deltas + gripper).
        state_dim: ``S``, size of ``observation.state``.

    Batch keys (LeRobot names): the observation encoder's inputs
    (``observation.images.<camera>`` ``(B, 3, H, W)`` in [0, 1], ``observation.tactile.<sensor>``
    model-ready ``(B, C, H', W')``, ``observation.gripper_closed`` ``(B,)`` bool),
    ``observation.state`` ``(B, S)``; for training also ``action`` ``(B, k, A)`` and
    ``action_is_pad`` ``(B, k)`` bool. A default-collated batch of
    :class:`tactile_zoo.data.EpisodeDataset` items works as is. State and actions are given in
    dataset units; the policy normalises them with the statistics from :meth:`set_normalization`.

    Call ``policy.eval()`` before a rollout and :meth:`reset` at every episode start;
    :meth:`select_action` never switches modes itself.
    """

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
        for name, value in (("action_dim", action_dim), ("state_dim", state_dim)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"ACTPolicy: {name} must be a positive int, got {value!r}")
        if obs_encoder.dim != config.dim_model:
            raise ValueError(
                f"ACTPolicy: the observation encoder emits dim={obs_encoder.dim} tokens but "
                f"config.dim_model={config.dim_model}; build it with dim={config.dim_model}"
            )
        self.config = dataclasses.replace(config)
        self.action_dim = action_dim
        self.state_dim = state_dim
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

    # ------------------------------------------------------------------ normalisation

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
        targets = (
            (STATE_KEY, self.state_dim, self.state_mean, self.state_std),
            (ACTION_KEY, self.action_dim, self.action_mean, self.action_std),
        )
        staged = []
        for key, dim, mean_buf, std_buf in targets:
            if key not in stats:
                raise KeyError(
                    f"normalisation stats need {STATE_KEY!r} and {ACTION_KEY!r} entries with "
                    f"'mean' and 'std'; {key!r} is missing (got {sorted(stats)})"
                )
            entry = stats[key]
            for stat in ("mean", "std"):
                if stat not in entry:
                    raise KeyError(f"normalisation stats[{key!r}] is missing {stat!r}")
                value = torch.as_tensor(entry[stat], dtype=torch.float32).flatten()
                if value.shape != (dim,):
                    raise ValueError(
                        f"normalisation stats[{key!r}][{stat!r}]: expected shape ({dim},), got "
                        f"{tuple(torch.as_tensor(entry[stat]).shape)}"
                    )
                check_finite(value, f"normalisation stats[{key!r}][{stat!r}]")
                if stat == "std":
                    if bool((value < 0).any()):
                        raise ValueError(
                            f"normalisation stats[{key!r}]['std'] has negative entries"
                        )
                    value = value.clamp_min(self.config.std_floor)
                staged.append((mean_buf if stat == "mean" else std_buf, value))
        with torch.no_grad():
            for buf, value in staged:
                buf.copy_(value)
            self.normalization_set.fill_(True)

    # ------------------------------------------------------------------ input checks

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
        recorded = self.config.input_shapes
        shapes = recorded
        if shapes is None:
            # First batch: its sizes become the policy's contract (saved with it).
            shapes = {}
            for key in image_keys:
                x = check_tensor(batch[key], key)
                if x.dim() != 4:
                    raise ValueError(
                        f"{key}: expected a 4-D image batch (B, C, H, W), got shape "
                        f"{tuple(x.shape)}"
                    )
                shapes[key] = tuple(x.shape[1:])
        for key in image_keys:
            x = check_tensor(batch[key], key)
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
        if recorded is None:
            self.config.input_shapes = shapes  # type: ignore[assignment]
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
        if not torch.is_floating_point(action):
            raise TypeError(f"{ACTION_KEY}: expected a floating-point tensor, got {action.dtype}")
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

    # ------------------------------------------------------------------ model

    def _encoder_inputs(
        self, latent_token: torch.Tensor, state_n: torch.Tensor, obs: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``[latent, state, observation tokens]`` ``(B, 2 + N, D)`` and positions
        ``(1, 2 + N, D)``."""
        tokens, obs_pos = self.obs_encoder(obs)
        state_token = self.state_proj(state_n)[:, None]
        dtype = tokens.dtype
        x = torch.cat((latent_token.to(dtype), state_token.to(dtype), tokens), dim=1)
        if torch.is_inference_mode_enabled():
            key = ("enc_pos", obs_pos.data_ptr(), obs_pos.shape, self.pos_1d._version, dtype)
            pos = self._inference_cache.get(key)
            if pos is None:
                pos = torch.cat((self.pos_1d[None].to(dtype), obs_pos.to(dtype)), dim=1)
                self._inference_cache = {
                    k: v for k, v in self._inference_cache.items() if k[0] != "enc_pos"
                }
                self._inference_cache[key] = pos
        else:
            pos = torch.cat((self.pos_1d[None].to(dtype), obs_pos.to(dtype)), dim=1)
        return x, pos

    def _decoder_queries(self, b: int, like: torch.Tensor) -> torch.Tensor:
        """Zeros ``(B, k, D)``: ACT's decoder inputs (the queries carry only positions)."""
        shape = (b, self.config.chunk_size, self.config.dim_model)
        if not torch.is_inference_mode_enabled():
            return like.new_zeros(shape)
        key = ("queries", shape, like.dtype, like.device)
        zeros = self._inference_cache.get(key)
        if zeros is None:
            zeros = like.new_zeros(shape)
            self._inference_cache[key] = zeros
        return zeros

    def _latent(
        self,
        state_n: torch.Tensor,
        action_n: torch.Tensor | None,
        pad: torch.Tensor | None,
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
        low = self._low_precision
        context = (
            torch.autocast(state.device.type, dtype=low)
            if low is not None
            else contextlib.nullcontext()
        )
        with context:
            latent_token, mu, logvar = self._latent(state_n, action_n, pad)
            x, pos = self._encoder_inputs(latent_token, state_n, batch)
            memory = self.encoder(x, pos)
        if low is not None:
            # The decoder and head (a few % of the FLOPs) regress the chunk in fp32, which
            # halves the deviation from fp32 actions.
            with torch.autocast(state.device.type, enabled=False):
                out, weights = self._decode_features(memory.float(), pos.float(), need_weights)
                return self.action_head(out), mu, logvar, weights
        out, weights = self._decode_features(memory, pos, need_weights)
        return self.action_head(out), mu, logvar, weights

    def _decode_features(
        self, memory: torch.Tensor, pos: torch.Tensor, need_weights: bool
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        queries = self._decoder_queries(memory.shape[0], memory)
        return self.decoder(
            queries, memory, self.query_pos[None].to(memory.dtype), pos, need_weights=need_weights
        )

    # ------------------------------------------------------------------ public API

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
        """``(B, chunk_size, A)`` actions in dataset units for the current observation (z = 0)."""
        state = self._check_batch(batch, training=False)
        if self.training:
            self._warn_once(
                "train_mode",
                "ACTPolicy is in training mode during inference (dropout active); call "
                "policy.eval() before rollouts",
            )
        pred, _, _, _ = self._run(batch, state)
        return pred.to(self.action_std.dtype) * self.action_std + self.action_mean

    @torch.inference_mode()
    def select_action(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, A)`` action for this control step, in dataset units.

        With ``temporal_ensemble_coeff`` set, a chunk is predicted at every step and folded
        into the :class:`TemporalEnsembler`; otherwise a chunk is predicted every
        ``n_action_steps`` steps and its first ``n_action_steps`` actions are returned in turn.
        """
        if self.ensembler is not None:
            return self.ensembler.update(self.predict_action_chunk(batch))
        if self._queue is None or self._queue_index >= self._queue.shape[1]:
            self._queue = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._queue_index = 0
        action = self._queue[:, self._queue_index].clone()
        self._queue_index += 1
        return action

    def reset(self) -> None:
        """Start a new episode: clear the ensembler / action queue."""
        if self.ensembler is not None:
            self.ensembler.reset()
        self._queue = None
        self._queue_index = 0

    def fused_for_inference(
        self, *, channels_last: bool = True, dtype: torch.dtype | None = None
    ) -> ACTPolicy:
        """A deployment copy: frozen BatchNorms folded into their convolutions, convolution
        weights in ``channels_last`` (oneDNN's fast layout on CPU), eval mode.

        Args:
            channels_last: Store 4-D weights channels-last.
            dtype: ``torch.bfloat16`` (or ``torch.float16``) for the opt-in low-precision path:
                the copy keeps its convolution / linear / attention weights of the observation
                encoder and transformer encoder in ``dtype`` (cast once, not at every step as
                a plain autocast would) and runs that part under ``torch.autocast``; the
                decoder and action head stay fp32. ``None`` keeps fp32 everywhere.

        fp32 copies give this policy's actions up to float rounding. The copy is for
        :meth:`select_action` / :meth:`predict_action_chunk` only: its state dict no longer
        matches the saved format, so :meth:`forward` (training) and :meth:`save_pretrained`
        refuse to run on it; save the original policy instead.
        """
        if dtype not in (None, torch.float32, torch.bfloat16, torch.float16):
            raise ValueError(
                f"fused_for_inference: dtype must be bfloat16, float16 or None, got {dtype}"
            )
        fused = copy.deepcopy(self)
        fused.eval()
        count = fold_frozen_batchnorm(fused.obs_encoder)
        if channels_last:
            fused.obs_encoder.to(memory_format=torch.channels_last)
        fused.requires_grad_(False)
        if dtype is not None and dtype != torch.float32:
            for part in (fused.obs_encoder, fused.encoder):
                for module in part.modules():
                    if isinstance(module, nn.Conv2d | nn.Linear | MultiHeadAttention):
                        for param in module.parameters(recurse=False):
                            param.data = param.data.to(dtype)
            fused._low_precision = dtype
        fused._inference_only = True
        fused.reset()
        fused._inference_cache = {}
        logger.info("fused_for_inference: folded %d BatchNorm layers (dtype %s)", count, dtype)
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
            backbone_ids |= {id(p) for p in tactile.parameters()}
        backbone, rest = [], []
        for p in self.parameters():
            if p.requires_grad:
                (backbone if id(p) in backbone_ids else rest).append(p)
        groups = [
            {"name": "policy", "params": rest, "lr": lr, "weight_decay": weight_decay},
            {
                "name": "backbone",
                "params": backbone,
                "lr": backbone_lr,
                "weight_decay": weight_decay,
            },
        ]
        return [g for g in groups if g["params"]]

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

    # ------------------------------------------------------------------ persistence

    def build_config(self) -> dict[str, Any]:
        """What ``config.json`` stores: kind ``act_policy``, the ACTConfig, the dims and the
        observation encoder's build config."""
        return {
            "kind": KIND,
            "name": "act",
            "kwargs": {
                "config": to_jsonable(self.config.to_dict()),
                "action_dim": self.action_dim,
                "state_dim": self.state_dim,
                "obs_encoder": get_build_config(self.obs_encoder),
            },
        }

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` (see :meth:`build_config`) and ``model.safetensors``
        (all weights, normalisation statistics included) to ``directory``."""
        self._refuse_if_inference_only("save_pretrained")
        self._tz_build_config = self.build_config()
        return super().save_pretrained(directory)


def _from_config(name: str, kwargs: dict[str, Any]) -> ACTPolicy:
    del name
    config = ACTConfig.from_dict(dict(kwargs["config"]))
    obs_cfg = dict(kwargs["obs_encoder"])
    if obs_cfg.get("kind") == "class":  # an ObservationEncoder built by hand, not by build()
        obs_encoder = build_from_config(obs_cfg)
        if not isinstance(obs_encoder, ObservationEncoder):
            raise ValueError(f"act_policy config: obs_encoder builds a {type(obs_encoder)}")
        return ACTPolicy(
            config,
            obs_encoder,
            action_dim=int(kwargs["action_dim"]),
            state_dim=int(kwargs["state_dim"]),
        )
    if obs_cfg.get("kind") != "observation_encoder":
        raise ValueError(
            f"act_policy config: obs_encoder must be an observation_encoder, got {obs_cfg}"
        )
    obs_kwargs = dict(obs_cfg["kwargs"])
    encoder = obs_kwargs.pop("encoder")
    fusion = obs_kwargs.pop("fusion") or "concat"
    fusion_kwargs = dict(obs_kwargs.pop("fusion_kwargs", None) or {})
    # Every weight, the fusion's included, is in the policy's safetensors; a fusion checkpoint
    # path from training time need not exist where the policy is deployed.
    fusion_kwargs.pop("checkpoint", None)
    obs_encoder = build(encoder, fusion, fusion_kwargs=fusion_kwargs, **obs_kwargs)
    return ACTPolicy(
        config,
        obs_encoder,
        action_dim=int(kwargs["action_dim"]),
        state_dim=int(kwargs["state_dim"]),
    )


register_factory(KIND, _from_config)
