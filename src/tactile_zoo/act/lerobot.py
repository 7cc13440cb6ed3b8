"""LeRobot ACT checkpoints in and out: the key mapping, the config mapping and the statistics.

A LeRobot 0.4.4 policy folder (what ``ACTPolicy.save_pretrained`` plus the processors'
``save_pretrained`` write)::

    config.json                                   the LeRobot ACTConfig (draccus JSON)
    model.safetensors                             the weights, LeRobot key names (model.*)
    policy_preprocessor.json (+ step .safetensors)   rename, batch, device, normalizer + stats
    policy_postprocessor.json (+ step .safetensors)  unnormalizer + stats, device

becomes a vision-only :class:`~tactile_zoo.act.ACTPolicy` (``tz.build(None, cameras=...)`` +
ACT) that maps the same raw observation (camera images in [0, 1], state in dataset units) to the
same unnormalised action chunk, and back (:func:`write_lerobot_act`). The architectures agree
layer for layer (post- or pre-norm transformer, DETR sine positions, the CVAE); what differs is
where normalisation lives. LeRobot normalises in its processors
(:mod:`tactile_zoo.act.lerobot_processors`); every mode it has is an affine map, so state and
action become the policy's ``state_*`` / ``action_*`` buffers (``ACTConfig.std_floor`` is set
low enough to leave them unclipped). The observation encoder applies ImageNet's mean/std to the
cameras itself, so a checkpoint loads only when LeRobot normalised its cameras with exactly
those, which LeRobot's training does by default (``dataset.use_imagenet_stats=True``); other
camera statistics, or ``IDENTITY``, cannot be represented and raise, naming the camera.

Strict: every LeRobot weight is mapped (:data:`KEY_PREFIXES`) or named in the error, every
``config.json`` field is mapped, checked or known to carry no model meaning
(:data:`IGNORED_FIELDS`), and every processor step is known; anything else raises naming it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypedDict

import torch
from safetensors.torch import save_file

from ..constants import (
    ACTION_KEY,
    CAMERA_PREFIX,
    CONFIG_NAME,
    STATE_KEY,
    WEIGHTS_NAME,
)
from ..hub import CheckpointFormatError, StateDict, load_state_dict_strict, read_state_dict
from ..hub.download import hub_download, hub_repo_id, missing_path_message
from ..layers.pos_embed import sine_1d
from ..observation import ObservationEncoder, build
from .config import ACTConfig
from .lerobot_processors import (
    EPS,
    NORM_MAP,
    POSTPROCESSOR_CONFIG,
    PREPROCESSOR_CONFIG,
    read_json,
    read_statistics,
    write_processors,
)
from .policy import ACTPolicy

logger = logging.getLogger(__name__)

#: The LeRobot release whose layout this module reads and writes.
LEROBOT_VERSION = "0.4.4"
#: LeRobot ``ACTPolicy`` state-dict name -> ours, as prefixes (ending in ".") or whole keys;
#: read in both directions. timm's ResNets name their weights as torchvision's do, so the
#: backbone maps by prefix alone.
KEY_PREFIXES: tuple[tuple[str, str], ...] = (
    ("model.backbone.", "obs_encoder.camera_encoder.backbone."),
    ("model.encoder_img_feat_input_proj.", "obs_encoder.camera_proj."),
    ("model.encoder_latent_input_proj.", "latent_proj."),
    ("model.encoder_robot_state_input_proj.", "state_proj."),
    ("model.encoder_1d_feature_pos_embed.weight", "pos_1d"),
    ("model.encoder.", "encoder."),
    ("model.decoder_pos_embed.weight", "query_pos"),
    ("model.decoder.", "decoder."),
    ("model.vae_encoder_cls_embed.weight", "vae_cls_embed"),
    ("model.vae_encoder_robot_state_input_proj.", "vae_state_proj."),
    ("model.vae_encoder_action_input_proj.", "vae_action_proj."),
    ("model.vae_encoder_latent_output_proj.", "vae_latent_proj."),
    ("model.vae_encoder.", "vae_encoder."),
    ("model.action_head.", "action_head."),
)
#: Inside the decoder layers LeRobot's cross-attention is ``multihead_attn``, ours ``cross_attn``.
_CROSS_ATTENTION = (".multihead_attn.", ".cross_attn.")
#: LeRobot stores the CVAE encoder's fixed sine table; ours is rebuilt, so it is checked, not
#: loaded.
VAE_POS_KEY = "model.vae_encoder_pos_enc"
#: Weights kept in another shape: LeRobot's ``nn.Embedding(1, D)`` vs our ``(1, 1, D)``.
_RESHAPED = {"vae_cls_embed": (1, 1, -1)}
#: Prefixes of checkpoints from before LeRobot's processors (normalisation inside the model).
_LEGACY_PREFIXES = ("normalize_inputs.", "normalize_targets.", "unnormalize_outputs.")

#: LeRobot ACTConfig fields that are ours under the same name.
SAME_FIELDS = (
    "chunk_size",
    "n_action_steps",
    "temporal_ensemble_coeff",
    "dim_model",
    "n_heads",
    "dim_feedforward",
    "feedforward_activation",
    "n_encoder_layers",
    "n_decoder_layers",
    "pre_norm",
    "dropout",
    "use_vae",
    "n_vae_encoder_layers",
    "latent_dim",
    "kl_weight",
)
#: LeRobot field -> our ACTConfig field.
RENAMED_FIELDS = {
    "optimizer_lr": "lr",
    "optimizer_lr_backbone": "backbone_lr",
    "optimizer_weight_decay": "weight_decay",
}
#: Fields that must hold the one value we represent (missing = LeRobot's default, that value).
REQUIRED_VALUES: dict[str, Any] = {
    "type": "act",
    "n_obs_steps": 1,
    "replace_final_stride_with_dilation": False,
    "use_peft": False,
}
#: Fields with no meaning for the model: runtime, hub and initialisation settings, and
#: ``normalization_mapping`` (the processors hold the modes that are applied).
IGNORED_FIELDS = frozenset(
    {
        "device",
        "use_amp",
        "push_to_hub",
        "repo_id",
        "private",
        "tags",
        "license",
        "pretrained_path",
        "pretrained_backbone_weights",
        "normalization_mapping",
    }
)
#: LeRobot's ``vision_backbone`` values whose torchvision weights map onto the timm model of
#: the same name key for key (LeRobot accepts only ResNets).
VISION_BACKBONES = ("resnet18", "resnet34", "resnet50", "resnet101", "resnet152")


def _unsupported(name: str, value: object, why: str) -> CheckpointFormatError:
    return CheckpointFormatError(
        f"LeRobot config.json field {name!r} = {value!r}: {why} (tactile_zoo reads LeRobot "
        f"{LEROBOT_VERSION} ACT checkpoints of vision-only policies)"
    )


# --------------------------------------------------------------------------- files


class _Folder:
    """The files of a local LeRobot policy folder or a hub repository (fetched on demand)."""

    def __init__(
        self, path_or_repo_id: str | Path, revision: str | None, cache_dir: str | Path | None
    ) -> None:
        self.repo = hub_repo_id(path_or_repo_id)
        self.revision, self.cache_dir = revision, cache_dir
        self.path = Path(path_or_repo_id).expanduser()
        if self.repo is None and not self.path.is_dir():
            raise FileNotFoundError(missing_path_message(path_or_repo_id))
        self.name = f"hub repository {self.repo!r}" if self.repo else str(self.path)

    def file(self, name: str) -> Path:
        if self.repo is not None:
            return hub_download(self.repo, name, revision=self.revision, cache_dir=self.cache_dir)
        path = self.path / name
        if not path.is_file():
            has = sorted(p.name for p in self.path.iterdir())
            raise FileNotFoundError(
                f"{path} not found: a LeRobot policy folder has {CONFIG_NAME}, {WEIGHTS_NAME}, "
                f"{PREPROCESSOR_CONFIG} and {POSTPROCESSOR_CONFIG} (LeRobot >= 0.4); "
                f"{self.path} has {has}"
            )
        return path

    def json(self, name: str) -> dict[str, Any]:
        return read_json(self.file(name))


# --------------------------------------------------------------------------- config


class PolicyDims(TypedDict):
    """The sizes :class:`~tactile_zoo.ACTPolicy` takes besides its config and encoder."""

    action_dim: int
    state_dim: int


@dataclass
class LeRobotACT:
    """A LeRobot ACT checkpoint in tactile_zoo terms (what :func:`from_lerobot` builds).

    Attributes:
        config: Our ACTConfig (``input_shapes`` = the camera shapes).
        cameras: Camera names, in LeRobot's feature order (its token order).
        vision_backbone: timm name of the camera CNN.
        state_dim: ``S``.
        action_dim: ``A``.
        stats: ``{"observation.state" | "action": {"mean", "std"}}`` for ``set_normalization``.
        weights: The state dict in our key names; LeRobot keys without a counterpart are kept
            under their own names, so the strict load lists them.
        source: Where it was read from.
    """

    config: ACTConfig
    cameras: tuple[str, ...]
    vision_backbone: str
    state_dim: int
    action_dim: int
    stats: dict[str, dict[str, torch.Tensor]] = field(default_factory=dict)
    weights: StateDict = field(default_factory=dict)
    source: str = ""

    @property
    def dims(self) -> PolicyDims:
        """``action_dim`` and ``state_dim``, as the policy's constructor takes them."""
        return {"action_dim": self.action_dim, "state_dim": self.state_dim}

    def build_obs_encoder(self) -> ObservationEncoder:
        """The vision-only observation encoder (random weights until :meth:`load_into`)."""
        return build(
            None,
            cameras=self.cameras,
            dim=self.config.dim_model,
            vision_backbone=self.vision_backbone,
            vision_pretrained=False,
        )

    def load_into(self, policy: _Loadable) -> None:
        """Set the statistics and load every weight strictly (one error lists every mismatch)."""
        policy.set_normalization(self.stats)
        own = policy.state_dict()
        weights = dict(self.weights)
        for key in ("state_mean", "state_std", "action_mean", "action_std", "normalization_set"):
            weights[key] = own[key]
        load_state_dict_strict(policy, weights, source=self.source)  # type: ignore[arg-type]
        for part in policy.modules():
            if hasattr(part, "weights_source"):
                part.weights_source = self.source


class _Loadable(Protocol):
    def set_normalization(self, stats: Mapping[str, Mapping[str, torch.Tensor]]) -> None: ...
    def state_dict(self) -> dict[str, Any]: ...
    def modules(self) -> Any: ...


def _features(values: Mapping[str, Any], name: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    raw = values.get(name)
    if not isinstance(raw, Mapping) or not raw:
        raise _unsupported(name, raw, "expected a mapping of features")
    out = {}
    for key, feature in raw.items():
        if not isinstance(feature, Mapping) or "type" not in feature or "shape" not in feature:
            raise _unsupported(name, {key: feature}, "each feature needs 'type' and 'shape'")
        out[str(key)] = (str(feature["type"]), tuple(int(s) for s in feature["shape"]))
    return out


def config_from_lerobot(values: Mapping[str, Any]) -> tuple[ACTConfig, dict[str, Any]]:
    """Our ACTConfig and the layout (``cameras``, ``image_shapes``, ``state_dim``,
    ``action_dim``, ``vision_backbone``) of a LeRobot ACT ``config.json`` mapping.

    Raises:
        CheckpointFormatError: a field that cannot be represented, or an unknown one, named.
    """
    handled = {*SAME_FIELDS, *RENAMED_FIELDS, *REQUIRED_VALUES, *IGNORED_FIELDS}
    handled |= {"input_features", "output_features", "vision_backbone"}
    unknown = sorted(set(values) - handled)
    if unknown:
        raise CheckpointFormatError(
            f"LeRobot config.json has fields {unknown} that tactile_zoo does not know (it reads "
            f"LeRobot {LEROBOT_VERSION} ACT configs; known: {sorted(handled)})"
        )
    for name, expected in REQUIRED_VALUES.items():
        value = values.get(name, expected)
        if value != expected:
            raise _unsupported(name, value, f"only {expected!r} can be represented")
    backbone = values.get("vision_backbone", "resnet18")
    if backbone not in VISION_BACKBONES:
        raise _unsupported("vision_backbone", backbone, f"supported: {list(VISION_BACKBONES)}")
    if values.get("feedforward_activation", "relu") not in ("relu", "gelu"):
        raise _unsupported(
            "feedforward_activation", values["feedforward_activation"], "only relu and gelu"
        )
    cameras: dict[str, tuple[int, int, int]] = {}
    state_dim = 0
    for key, (kind, shape) in _features(values, "input_features").items():
        if kind == "VISUAL" and key.startswith(CAMERA_PREFIX) and len(key) > len(CAMERA_PREFIX):
            if len(shape) != 3 or shape[0] != 3:
                raise _unsupported("input_features", {key: shape}, "cameras are (3, H, W)")
            cameras[key[len(CAMERA_PREFIX) :]] = (shape[0], shape[1], shape[2])
        elif kind == "STATE" and key == STATE_KEY and len(shape) == 1:
            state_dim = shape[0]
        else:
            raise _unsupported(
                "input_features",
                {key: kind},
                f"only cameras ({CAMERA_PREFIX}<name>, VISUAL) and {STATE_KEY!r} (STATE) map "
                "onto a tactile_zoo policy",
            )
    if not cameras or not state_dim:
        raise _unsupported(
            "input_features",
            sorted(_features(values, "input_features")),
            f"a tactile_zoo ACT needs at least one camera and {STATE_KEY!r}",
        )
    outputs = _features(values, "output_features")
    if list(outputs) != [ACTION_KEY] or outputs[ACTION_KEY][0] != "ACTION":
        raise _unsupported("output_features", outputs, f"expected one {ACTION_KEY!r} (ACTION)")
    action_shape = outputs[ACTION_KEY][1]
    if len(action_shape) != 1:
        raise _unsupported("output_features", outputs, "the action must be a vector")
    kwargs: dict[str, Any] = {f: values[f] for f in SAME_FIELDS if f in values}
    kwargs.update(
        {ours: values[theirs] for theirs, ours in RENAMED_FIELDS.items() if theirs in values}
    )
    kwargs.setdefault("temporal_ensemble_coeff", None)  # LeRobot's default, unlike ours
    kwargs.setdefault("chunk_size", 100)
    kwargs.setdefault("n_action_steps", 100)
    kwargs["input_shapes"] = {CAMERA_PREFIX + c: s for c, s in cameras.items()}
    try:
        config = ACTConfig(**kwargs)
    except (TypeError, ValueError) as err:
        raise CheckpointFormatError(f"LeRobot config.json: {err}") from err
    layout = {
        "cameras": tuple(cameras),
        "state_dim": state_dim,
        "action_dim": action_shape[0],
        "vision_backbone": backbone,
    }
    return config, layout


def config_to_lerobot(
    config: ACTConfig,
    cameras: Mapping[str, tuple[int, ...]],
    state_dim: int,
    action_dim: int,
    vision_backbone: str,
) -> dict[str, Any]:
    """The LeRobot 0.4.4 ``config.json`` mapping of a vision-only policy (field order as LeRobot
    writes it). ``grad_clip_norm`` is LeRobot's training setting and ``std_floor`` is already
    applied to the statistics, so neither is written."""

    def feature(kind: str, shape: tuple[int, ...]) -> dict[str, Any]:
        return {"type": kind, "shape": list(shape)}

    inputs = {CAMERA_PREFIX + c: feature("VISUAL", tuple(s)) for c, s in cameras.items()}
    inputs[STATE_KEY] = feature("STATE", (state_dim,))
    return {
        "type": "act",
        "n_obs_steps": 1,
        "input_features": inputs,
        "output_features": {ACTION_KEY: feature("ACTION", (action_dim,))},
        "device": "cpu",
        "use_amp": False,
        "use_peft": False,
        "push_to_hub": False,
        "repo_id": None,
        "private": None,
        "tags": None,
        "license": None,
        "pretrained_path": None,
        "chunk_size": config.chunk_size,
        "n_action_steps": config.n_action_steps,
        "normalization_mapping": dict(NORM_MAP),
        "vision_backbone": vision_backbone,
        "pretrained_backbone_weights": None,
        "replace_final_stride_with_dilation": False,
        **{f: getattr(config, f) for f in SAME_FIELDS if f not in ("chunk_size", "n_action_steps")},
        **{theirs: getattr(config, ours) for theirs, ours in RENAMED_FIELDS.items()},
    }


# --------------------------------------------------------------------------- weights


def _rename(key: str, forward: bool) -> str | None:
    src, dst = (0, 1) if forward else (1, 0)
    for pair in KEY_PREFIXES:
        prefix = pair[src]
        if key == prefix or (prefix.endswith(".") and key.startswith(prefix)):
            out = pair[dst] + key[len(prefix) :]
            if out.startswith(("decoder.layers.", "model.decoder.layers.")):
                old, new = _CROSS_ATTENTION if forward else _CROSS_ATTENTION[::-1]
                out = out.replace(old, new)
            return out
    return None


def state_dict_from_lerobot(weights: Mapping[str, torch.Tensor], config: ACTConfig) -> StateDict:
    """LeRobot key names -> ours (:data:`KEY_PREFIXES`); unmapped keys stay as they are, so a
    strict load names them. The CVAE's fixed sine table is checked against ours and dropped.

    Raises:
        CheckpointFormatError: the checkpoint keeps its normalisation in the model (LeRobot
            < 0.4), or its CVAE sine table is not the one ACT defines.
    """
    legacy = sorted(k for k in weights if k.startswith(_LEGACY_PREFIXES))
    if legacy:
        raise CheckpointFormatError(
            f"this checkpoint keeps its normalisation in {WEIGHTS_NAME} ({legacy[:3]}...): it "
            "predates LeRobot's processor files (0.4). Convert it with LeRobot's "
            "`python -m lerobot.processor.migrate_policy_normalization`, then load the result"
        )
    out: StateDict = {}
    for key, value in weights.items():
        if key == VAE_POS_KEY:
            expected = sine_1d(value.shape[1], value.shape[2])[None]
            if value.shape != expected.shape or not torch.allclose(value, expected, atol=1e-5):
                raise CheckpointFormatError(
                    f"{VAE_POS_KEY} {tuple(value.shape)} is not ACT's fixed sine table of the "
                    "CVAE inputs; tactile_zoo rebuilds that table and cannot load another"
                )
            continue
        ours = _rename(key, forward=True)
        if ours is None:
            out[key] = value
            continue
        out[ours] = value.reshape(_RESHAPED[ours]) if ours in _RESHAPED else value
    return out


def state_dict_to_lerobot(weights: Mapping[str, torch.Tensor], config: ACTConfig) -> StateDict:
    """Ours -> LeRobot key names, plus the CVAE sine table LeRobot stores; our normalisation
    buffers are left out (they go to the processors)."""
    out: StateDict = {}
    for key, value in weights.items():
        if key in ("state_mean", "state_std", "action_mean", "action_std", "normalization_set"):
            continue
        theirs = _rename(key, forward=False)
        if theirs is None:
            raise CheckpointFormatError(f"to_lerobot: no LeRobot counterpart for weight {key!r}")
        value = value.reshape(1, -1) if key in _RESHAPED else value
        out[theirs] = value.detach().to("cpu", torch.float32).contiguous()
    if config.use_vae:
        out[VAE_POS_KEY] = sine_1d(config.chunk_size + 2, config.dim_model)[None]
    return out


# --------------------------------------------------------------------------- entry points


def read_lerobot_act(
    path_or_repo_id: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
) -> LeRobotACT:
    """Read a LeRobot ACT policy folder or hub repository (layout in the module docstring).

    Raises:
        FileNotFoundError: the folder or one of its files is missing (the message lists what
            the folder has).
        CheckpointFormatError: a config field, processor step or statistic that a vision-only
            tactile_zoo ACT cannot represent, named.
    """
    folder = _Folder(path_or_repo_id, revision, cache_dir)
    config, layout = config_from_lerobot(folder.json(CONFIG_NAME))
    stats, floor = read_statistics(
        folder.file, layout["cameras"], layout["state_dim"], layout["action_dim"]
    )
    config.std_floor = floor
    weights_path = folder.file(WEIGHTS_NAME)
    weights = state_dict_from_lerobot(read_state_dict(weights_path), config)
    return LeRobotACT(
        config=config,
        cameras=layout["cameras"],
        vision_backbone=layout["vision_backbone"],
        state_dim=layout["state_dim"],
        action_dim=layout["action_dim"],
        stats=stats,
        weights=weights,
        source=f"LeRobot ACT {weights_path}",
    )


class _Exportable(Protocol):
    config: ACTConfig
    obs_encoder: ObservationEncoder
    action_dim: int
    state_dim: int

    def state_dict(self) -> dict[str, Any]: ...


def write_lerobot_act(policy: _Exportable, directory: str | Path) -> Path:
    """Write a vision-only policy as a LeRobot 0.4.4 ACT folder (layout in the module
    docstring; ``LeRobot``'s ``ACTPolicy.from_pretrained`` and
    ``PolicyProcessorPipeline.from_pretrained`` read it). The state statistics are written as
    ``std - eps`` so LeRobot's ``std + eps`` gives back the policy's own.

    Raises:
        ValueError: the policy has tactile inputs, delta actions, a camera CNN LeRobot cannot
            build, or no recorded camera sizes (``config.input_shapes``).
    """
    obs, config = policy.obs_encoder, policy.config
    if obs.tactile_encoder is not None:
        raise ValueError(
            "to_lerobot: LeRobot's ACT reads cameras and the state only, and this policy has "
            f"tactile sensors {list(obs.tactile_sensors)}; only vision-only policies "
            "(tz.build(None, ...)) can be written"
        )
    if config.action_mode != "absolute":
        raise ValueError(
            f"to_lerobot: ACTConfig.action_mode={config.action_mode!r}; LeRobot's ACT predicts "
            "absolute actions only"
        )
    if obs.vision_backbone not in VISION_BACKBONES:
        raise ValueError(
            f"to_lerobot: vision_backbone {obs.vision_backbone!r} is not one LeRobot builds "
            f"with torchvision key names ({list(VISION_BACKBONES)})"
        )
    shapes = config.input_shapes or {}
    missing = [c for c in obs.cameras if CAMERA_PREFIX + c not in shapes]
    if missing:
        raise ValueError(
            f"to_lerobot: the image size of cameras {missing} is unknown (LeRobot's config "
            "needs it): set config.input_shapes, or run one batch through the policy first"
        )
    cameras = {c: tuple(shapes[CAMERA_PREFIX + c]) for c in obs.cameras}
    values = config_to_lerobot(
        config, cameras, policy.state_dim, policy.action_dim, obs.vision_backbone
    )
    own = policy.state_dict()
    state_std = (own["state_std"].double() - EPS).clamp_min(0.0)
    stats = {
        STATE_KEY: {"mean": own["state_mean"], "std": state_std},
        ACTION_KEY: {"mean": own["action_mean"], "std": own["action_std"]},
    }
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / CONFIG_NAME).write_text(json.dumps(values, indent=4) + "\n")
    save_file(state_dict_to_lerobot(own, config), str(out / WEIGHTS_NAME), {"format": "pt"})
    write_processors(
        out, values["input_features"], values["output_features"], tuple(cameras), stats
    )
    logger.info("wrote LeRobot %s ACT folder %s", LEROBOT_VERSION, out)
    return out


def from_lerobot(
    path_or_repo_id: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
) -> ACTPolicy:
    """A vision-only :class:`~tactile_zoo.act.ACTPolicy` from a LeRobot 0.4.4 ACT folder or hub
    repository (weights and processor statistics; same raw observation -> same action chunk).
    Mapping and refusals: the module docstring."""
    checkpoint = read_lerobot_act(path_or_repo_id, revision=revision, cache_dir=cache_dir)
    policy = ACTPolicy(checkpoint.config, checkpoint.build_obs_encoder(), **checkpoint.dims)
    checkpoint.load_into(policy)
    return policy


def to_lerobot(policy: ACTPolicy, directory: str | Path) -> Path:
    """Write the vision-only ``policy`` as a LeRobot 0.4.4 ACT folder (``config.json``,
    ``model.safetensors``, processors with the statistics; see :func:`write_lerobot_act`)."""
    policy._refuse_if_inference_only("to_lerobot")
    return write_lerobot_act(policy, directory)


__all__ = [
    "KEY_PREFIXES",
    "LEROBOT_VERSION",
    "LeRobotACT",
    "config_from_lerobot",
    "config_to_lerobot",
    "from_lerobot",
    "read_lerobot_act",
    "state_dict_from_lerobot",
    "state_dict_to_lerobot",
    "to_lerobot",
    "write_lerobot_act",
]
