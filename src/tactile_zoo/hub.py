"""Saving and loading weights: our own folders, upstream checkpoints and the Hugging Face hub.

This module does file I/O only. Our format is a folder with ``config.json`` (what to build:
``kind``, ``name`` and ``kwargs``) and ``model.safetensors`` (the state dict). It is read from a
local folder, a local ``model.safetensors`` file (with ``config.json`` beside it) or a hub
repository id, optionally pinned to a revision. Upstream checkpoints (safetensors, or
``.pth``/``.ckpt`` pickles read only with ``torch.load(weights_only=True)``) go through each
component's key mapping. Loading is strict by default: any missing key, unexpected key or shape
mismatch is an error that lists them all.

What a ``kind`` means and how a config becomes a module is :mod:`tactile_zoo.registry`'s
business. :class:`PretrainedMixin` records what built a module (the registry's name and
arguments, or its own constructor arguments) and hands configs it reads to the builder the
registry installs with :func:`set_config_builder`: hub sits below the registry and never
imports it.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import logging
import pickle
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors.torch import load_file, save_file
from torch import nn

# Also importable from here, as before; their home is tactile_zoo.constants.
from .constants import CONFIG_NAME, WEIGHTS_NAME

logger = logging.getLogger(__name__)

#: Version of the config.json layout written by :meth:`PretrainedMixin.save_pretrained`.
FORMAT_VERSION = 1

StateDict = dict[str, torch.Tensor]
ModuleT = TypeVar("ModuleT", bound="PretrainedMixin")


class CheckpointMismatchError(RuntimeError):
    """A state dict does not match a module: lists missing, unexpected and mis-shaped keys."""

    def __init__(
        self,
        source: str,
        missing: list[str],
        unexpected: list[str],
        mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]],
    ) -> None:
        self.missing = missing
        self.unexpected = unexpected
        self.mismatched = mismatched
        parts = [f"strict load of {source} failed:"]
        if missing:
            parts.append(f"  {len(missing)} missing key(s): {_abbrev(missing)}")
        if unexpected:
            parts.append(f"  {len(unexpected)} unexpected key(s): {_abbrev(unexpected)}")
        if mismatched:
            shown = [f"{k}: checkpoint {tuple(c)} vs model {tuple(m)}" for k, c, m in mismatched]
            parts.append(f"  {len(mismatched)} shape mismatch(es): {_abbrev(shown)}")
        super().__init__("\n".join(parts))


class CheckpointFormatError(ValueError):
    """A checkpoint file cannot be read safely or has an unknown layout."""


def _abbrev(items: list[str], limit: int = 25) -> str:
    head = ", ".join(items[:limit])
    return head if len(items) <= limit else f"{head}, ... (+{len(items) - limit} more)"


def read_state_dict(path: str | Path) -> StateDict:
    """Read a flat ``{key: tensor}`` state dict from a safetensors or pickle checkpoint.

    Pickles (``.pth``, ``.pt``, ``.ckpt``, ``.bin``) are read only with
    ``torch.load(weights_only=True)``, which refuses arbitrary Python objects. A Lightning-style
    ``{"state_dict": ...}`` wrapper is unwrapped.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointFormatError: the file cannot be read safely or holds no state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    if path.suffix == ".safetensors":
        return load_file(str(path), device="cpu")
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError) as err:
        raise CheckpointFormatError(
            f"{path} cannot be read with torch.load(weights_only=True): it pickles Python objects "
            "beyond tensors (optimizer state, configs). tactile_zoo never unpickles arbitrary "
            "code; use the released .safetensors file instead, or re-save only the state dict. "
            f"Underlying error: {str(err).splitlines()[0]}"
        ) from err
    return unwrap_state_dict(obj, str(path))


def unwrap_state_dict(obj: object, source: str) -> StateDict:
    """Return the tensor mapping inside ``obj`` (a state dict or ``{"state_dict": ...}``)."""
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not obj:
        raise CheckpointFormatError(f"{source} holds no state dict (got {type(obj).__name__})")
    non_tensors = [k for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if non_tensors:
        raise CheckpointFormatError(
            f"{source}: expected a mapping of tensors, found non-tensor entries {_abbrev(non_tensors)}"
        )
    return {str(k): v for k, v in obj.items()}


def load_state_dict_strict(
    module: nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    *,
    strict: bool = True,
    source: str = "checkpoint",
) -> None:
    """Load ``state_dict`` into ``module``; with ``strict`` any discrepancy raises.

    Unlike ``nn.Module.load_state_dict(strict=True)``, shape mismatches are collected with the
    key lists, so one error names everything that is wrong. With ``strict=False`` matching
    entries load and the discrepancies are logged as a warning.

    Raises:
        CheckpointMismatchError: ``strict`` and keys are missing, unexpected or mis-shaped.
    """
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    mismatched = [
        (k, tuple(state_dict[k].shape), tuple(expected[k].shape))
        for k in sorted(set(expected) & set(state_dict))
        if tuple(state_dict[k].shape) != tuple(expected[k].shape)
    ]
    if missing or unexpected or mismatched:
        err = CheckpointMismatchError(source, missing, unexpected, mismatched)
        if strict:
            raise err
        logger.warning("%s (loading the matching entries because strict=False)", err)
    bad = {k for k, _, _ in mismatched}
    loadable = {k: v for k, v in state_dict.items() if k in expected and k not in bad}
    module.load_state_dict(loadable, strict=False)


@dataclass(frozen=True)
class WeightSource:
    """Where a component's released weights live on the Hugging Face hub.

    Attributes:
        repo_id: ``"org/name"``.
        files: Files to fetch, relative to the repository root.
        revision: Commit sha the files are pinned to (``None`` follows ``main``).
        repo_type: ``"model"`` or ``"dataset"``.
        entry: Path, relative to the repository root, handed to the component's checkpoint
            reader (a file, or a folder for multi-file layouts); defaults to ``files[0]``.
        licence: Licence of the weights (SPDX-like id).
    """

    repo_id: str
    files: tuple[str, ...]
    revision: str | None = None
    repo_type: str = "model"
    entry: str | None = None
    licence: str = "unknown"

    def describe(self) -> str:
        rev = f"@{self.revision[:12]}" if self.revision else "@main"
        kind = "" if self.repo_type == "model" else f"{self.repo_type}:"
        return f"hf://{kind}{self.repo_id}{rev}/{self.entry or self.files[0]}"


def _hub_download(
    repo_id: str,
    filename: str,
    *,
    revision: str | None,
    repo_type: str = "model",
    cache_dir: str | Path | None = None,
) -> Path:
    from huggingface_hub import hf_hub_download

    try:
        local = hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            repo_type=repo_type,
            cache_dir=str(cache_dir) if cache_dir is not None else None,
            library_name="tactile-zoo",
        )
    except Exception as err:  # huggingface_hub raises several unrelated error types here
        raise FileNotFoundError(
            f"could not get {filename!r} from the hub repository {repo_id!r} "
            f"(revision {revision or 'main'}, repo_type {repo_type}); offline runs need the file in "
            f"the Hugging Face cache. Underlying error: {type(err).__name__}: {err}"
        ) from err
    return Path(str(local))


def resolve_weight_source(source: WeightSource, *, cache_dir: str | Path | None = None) -> Path:
    """Fetch (or find in the cache) every file of ``source``; return the local ``entry`` path."""
    opts = {"revision": source.revision, "repo_type": source.repo_type, "cache_dir": cache_dir}
    local_files = [_hub_download(source.repo_id, f, **opts) for f in source.files]
    entry = source.entry or source.files[0]
    # hf_hub_download returns <snapshot>/<file>; the snapshot root is shared by all files.
    snapshot_root = Path(str(local_files[0])[: -len(source.files[0])])
    return snapshot_root / entry


#: Builds the (unloaded) module a ``config.json`` mapping describes.
ConfigBuilder = Callable[[Mapping[str, Any]], nn.Module]
_config_builder: ConfigBuilder | None = None

#: Marks a constructor argument that is itself a component, stored as its own config.
COMPONENT_ARG = "__component__"


def set_config_builder(builder: ConfigBuilder) -> None:
    """Install the function :meth:`PretrainedMixin.from_pretrained` builds configs with; the
    registry does so on import, and ``import tactile_zoo`` always imports the registry."""
    global _config_builder
    _config_builder = builder


def _installed_builder() -> ConfigBuilder:
    if _config_builder is None:
        raise RuntimeError("no config builder installed: import tactile_zoo.registry first")
    return _config_builder


def resolve_pretrained(
    path_or_id: str | Path, *, revision: str | None = None, cache_dir: str | Path | None = None
) -> tuple[Path, Path]:
    """The local ``(config.json, model.safetensors)`` of a saved folder, file or hub id."""
    path = Path(path_or_id)
    if path.is_dir():
        config, weights = path / CONFIG_NAME, path / WEIGHTS_NAME
    elif path.is_file():
        config, weights = path.parent / CONFIG_NAME, path
    elif (
        isinstance(path_or_id, str)
        and path_or_id.count("/") == 1
        and not path_or_id.startswith((".", "/"))
    ):
        config = _hub_download(path_or_id, CONFIG_NAME, revision=revision, cache_dir=cache_dir)
        weights = _hub_download(path_or_id, WEIGHTS_NAME, revision=revision, cache_dir=cache_dir)
    else:
        raise FileNotFoundError(
            f"{path_or_id!r} is neither a local folder, a local file, nor a hub id 'org/name'"
        )
    for f in (config, weights):
        if not f.is_file():
            raise FileNotFoundError(
                f"{f} not found: a tactile_zoo checkpoint is a folder with {CONFIG_NAME} and "
                f"{WEIGHTS_NAME} (written by save_pretrained)"
            )
    return config, weights


def read_config(config_path: str | Path) -> dict[str, Any]:
    """Read a tactile_zoo ``config.json`` and check its layout (not whether its kind exists)."""
    config_path = Path(config_path)
    try:
        cfg = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointFormatError(f"{config_path} is not valid JSON: {err}") from err
    missing = [k for k in ("kind", "name", "kwargs") if k not in cfg]
    if missing or not isinstance(cfg["kwargs"], dict):
        raise CheckpointFormatError(
            f"{config_path} is not a tactile_zoo config: expected keys kind, name and kwargs "
            f"(a mapping), missing {missing}"
        )
    return cfg


def load_pretrained(
    path_or_id: str | Path,
    build: ConfigBuilder,
    *,
    revision: str | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
) -> nn.Module:
    """Read a saved folder (see :func:`resolve_pretrained`), ``build`` its config, load its weights.

    Raises:
        FileNotFoundError: no such folder, file or hub file.
        CheckpointFormatError: ``config.json`` is malformed or names no known component.
        CheckpointMismatchError: ``strict`` and the weights do not match the built module.
    """
    config_path, weights_path = resolve_pretrained(
        path_or_id, revision=revision, cache_dir=cache_dir
    )
    cfg = read_config(config_path)
    module = build(cfg)
    load_state_dict_strict(
        module, load_file(str(weights_path), device="cpu"), strict=strict, source=str(weights_path)
    )
    logger.info("loaded %s %r from %s", cfg["kind"], cfg["name"], weights_path)
    for part in module.modules():  # every component inside now holds saved weights too
        if isinstance(part, PretrainedMixin):
            part.weights_source = str(weights_path)
    return module


def to_jsonable(value: Any) -> Any:
    """Convert constructor arguments to JSON types (tuples -> lists, dataclasses -> dicts)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, bool | int | float | str) or value is None:
        return value
    raise TypeError(
        f"cannot store argument of type {type(value).__name__} in config.json; "
        "pass JSON-compatible values (numbers, strings, lists, dicts)"
    )


def _recording(init: Callable[..., None]) -> Callable[..., None]:
    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        # Only the outermost constructor records: the super().__init__ calls it makes find the
        # slot taken. object.__setattr__ because nn.Module.__init__ has not run yet.
        if "_tz_init_args" not in self.__dict__:
            object.__setattr__(self, "_tz_init_args", (args, kwargs))
        init(self, *args, **kwargs)

    __init__._tz_records = True  # type: ignore[attr-defined]
    return __init__


def _dataclass_hint(cls: type, param: str) -> type | None:
    """The dataclass that ``cls.__init__`` annotates ``param`` with (``Config`` or
    ``Config | None``), or ``None``."""
    try:
        hint = typing.get_type_hints(inspect.unwrap(cls.__init__)).get(param)
    except (NameError, TypeError):  # an annotation that cannot be resolved at runtime
        return None
    found = [
        t
        for t in (hint, *typing.get_args(hint))
        if isinstance(t, type) and dataclasses.is_dataclass(t)
    ]
    return found[0] if len(found) == 1 else None


def init_kwargs(cls: type, kwargs: Mapping[str, Any], build: ConfigBuilder) -> dict[str, Any]:
    """Constructor arguments of ``cls`` from a class config's ``kwargs``: the inverse of
    :meth:`PretrainedMixin.pretrained_config` (dataclasses rebuilt from ``__init__``'s
    annotations, nested components through ``build``)."""
    out = {}
    for name, value in kwargs.items():
        if isinstance(value, Mapping) and set(value) == {COMPONENT_ARG}:
            value = build(value[COMPONENT_ARG])
        elif isinstance(value, Mapping) and (config_type := _dataclass_hint(cls, name)):
            value = config_type(**value)
        out[name] = value
    return out


class PretrainedMixin:
    """``save_pretrained`` / ``from_pretrained`` and checkpoint key mapping for a component.

    Every subclass records the arguments of its constructor (as huggingface_hub's
    ``ModelHubMixin`` does), so any instance can be saved: a module built by the registry
    writes its registry name and overrides, any other writes its class path and arguments.
    Arguments must be JSON values, dataclasses annotated as such in ``__init__``, or other
    components.

    Subclasses override :meth:`checkpoint_filter` to map an upstream state dict onto their own
    key names (like timm's ``checkpoint_filter_fn``), or :meth:`read_checkpoint` for
    multi-file layouts.
    """

    #: Where the weights came from (a file, folder or hub path), ``None`` while they are the
    #: random initialisation: the guard against training on a frozen random encoder reads it.
    weights_source: str | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # Wrap the constructor the class uses, its own or one inherited from a non-mixin base;
        # one inherited from a recording class already records.
        if not getattr(cls.__init__, "_tz_records", False):
            cls.__init__ = _recording(cls.__init__)  # type: ignore[misc]

    def pretrained_config(self) -> dict[str, Any]:
        """What ``config.json`` stores: the registry's record ``{kind, name, kwargs}`` when the
        module was built by name, else ``{"kind": "class", "name": <class path>, "kwargs"}``.

        Raises:
            ValueError: the class lives outside tactile_zoo or was called with ``*args``.
            TypeError: an argument cannot be stored as JSON.
        """
        built = self.__dict__.get("_tz_build_config")
        if built is not None:
            return built
        cls = type(self)
        path = f"{cls.__module__}.{cls.__qualname__}"
        if not cls.__module__.startswith("tactile_zoo.") or "<locals>" in path:
            raise ValueError(
                f"{path} cannot be rebuilt from config.json: only tactile_zoo classes load by "
                "class path; register a builder (register_encoder, register_fusion) instead"
            )
        args, kwargs = self.__dict__.get("_tz_init_args", ((), {}))
        bound = inspect.signature(cls.__init__).bind(self, *args, **kwargs)
        stored: dict[str, Any] = {}
        for name, value in list(bound.arguments.items())[1:]:
            kind = bound.signature.parameters[name].kind
            if kind is inspect.Parameter.VAR_POSITIONAL:
                raise ValueError(f"{path}: *{name} arguments cannot be stored in config.json")
            for key, v in (
                value.items() if kind is inspect.Parameter.VAR_KEYWORD else [(name, value)]
            ):
                stored[key] = self._store_arg(cls, key, v)
        return {"kind": "class", "name": path, "kwargs": stored}

    @staticmethod
    def _store_arg(cls: type, name: str, value: Any) -> Any:
        if isinstance(value, PretrainedMixin):
            return {COMPONENT_ARG: value.pretrained_config()}
        if dataclasses.is_dataclass(value) and _dataclass_hint(cls, name) is not type(value):
            raise TypeError(
                f"{cls.__name__}({name}=...): a {type(value).__name__} is stored only when "
                f"__init__ annotates {name} with it"
            )
        return to_jsonable(value)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` (see :meth:`pretrained_config`) and ``model.safetensors`` to
        ``directory``; return it."""
        assert isinstance(self, nn.Module)
        cfg = {**self.pretrained_config(), "format_version": FORMAT_VERSION}
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(tensors, str(directory / WEIGHTS_NAME), metadata={"format": "pt"})
        (directory / CONFIG_NAME).write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
        logger.info("saved %s %r to %s", cfg["kind"], cfg["name"], directory)
        return directory

    @classmethod
    def from_pretrained(
        cls: type[ModuleT],
        path_or_id: str | Path,
        *,
        revision: str | None = None,
        strict: bool = True,
        cache_dir: str | Path | None = None,
    ) -> ModuleT:
        """Load a component saved by ``save_pretrained`` (see :func:`load_pretrained`).

        Raises:
            TypeError: the folder holds another class of component.
        """
        module = load_pretrained(
            path_or_id, _installed_builder(), revision=revision, strict=strict, cache_dir=cache_dir
        )
        if not isinstance(module, cls):
            raise TypeError(
                f"{path_or_id} holds a {type(module).__name__}, not a {cls.__name__}; "
                "use tactile_zoo.from_pretrained to load any component"
            )
        return module

    def checkpoint_filter(self, state_dict: StateDict) -> StateDict:
        """Map an upstream state dict to this module's key names (identity by default)."""
        return state_dict

    def read_checkpoint(self, path: Path) -> StateDict:
        """Read the upstream checkpoint at ``path`` into this module's key layout."""
        if path.is_dir():
            raise CheckpointFormatError(
                f"{type(self).__name__} takes a checkpoint file, got the folder {path} "
                f"(a folder must hold {CONFIG_NAME} and {WEIGHTS_NAME} from save_pretrained)"
            )
        return self.checkpoint_filter(read_state_dict(path))

    def load_checkpoint(self, path: str | Path, *, strict: bool = True) -> None:
        """Load a checkpoint: our own saved folder, or an upstream file through the key mapping."""
        assert isinstance(self, nn.Module)
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"checkpoint not found: {path}")
        if path.is_dir() and (path / CONFIG_NAME).is_file() and (path / WEIGHTS_NAME).is_file():
            saved = read_config(path / CONFIG_NAME)["name"]
            own = (self.__dict__.get("_tz_build_config") or {}).get("name", saved)
            if saved != own:
                logger.warning("loading weights saved for %r into %r from %s", saved, own, path)
            state_dict = load_file(str(path / WEIGHTS_NAME), device="cpu")
        else:
            state_dict = self.read_checkpoint(path)
        load_state_dict_strict(self, state_dict, strict=strict, source=str(path))
        for part in self.modules():
            if isinstance(part, PretrainedMixin):
                part.weights_source = str(path)
        logger.info("loaded checkpoint %s into %s", path, type(self).__name__)
