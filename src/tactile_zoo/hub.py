"""Saving and loading weights: our own folders, upstream checkpoints and the Hugging Face hub.

Our format is a folder with ``config.json`` (what to build: component kind, registry name and
constructor arguments) and ``model.safetensors`` (the state dict). It is read from a local
folder, a local ``model.safetensors`` file (with ``config.json`` beside it) or a hub repository
id, optionally pinned to a revision. Upstream checkpoints (safetensors, or ``.pth``/``.ckpt``
pickles read only with ``torch.load(weights_only=True)``) go through each component's key
mapping. Loading is strict by default: any missing key, unexpected key or shape mismatch is an
error that lists them all.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pickle
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors.torch import load_file, save_file
from torch import nn

logger = logging.getLogger(__name__)

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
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


# --------------------------------------------------------------------------- state dicts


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


# --------------------------------------------------------------------------- hub sources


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
    local_files = [
        _hub_download(
            source.repo_id,
            f,
            revision=source.revision,
            repo_type=source.repo_type,
            cache_dir=cache_dir,
        )
        for f in source.files
    ]
    entry = source.entry or source.files[0]
    # hf_hub_download returns <snapshot>/<file>; the snapshot root is shared by all files.
    snapshot_root = Path(str(local_files[0])[: -len(source.files[0])])
    return snapshot_root / entry


# --------------------------------------------------------------------------- factories

Factory = Callable[[str, dict[str, Any]], nn.Module]
_FACTORIES: dict[str, Factory] = {}


def register_factory(kind: str, factory: Factory) -> None:
    """Register how ``config.json`` files of ``kind`` are turned back into modules."""
    if kind in _FACTORIES:
        raise ValueError(f"a factory for kind {kind!r} is already registered")
    _FACTORIES[kind] = factory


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


def set_build_config(module: nn.Module, kind: str, name: str, kwargs: Mapping[str, Any]) -> None:
    """Record what built ``module`` so that ``save_pretrained`` can write it to config.json."""
    module._tz_build_config = {"kind": kind, "name": name, "kwargs": to_jsonable(dict(kwargs))}


def get_build_config(module: nn.Module) -> dict[str, Any]:
    cfg = getattr(module, "_tz_build_config", None)
    if cfg is None:
        raise ValueError(
            f"{type(module).__name__} was not built through tactile_zoo (create_encoder, "
            "create_fusion, build, ...), so there is no config to save with its weights"
        )
    return cfg


def _resolve_pretrained(
    path_or_id: str | Path, *, revision: str | None, cache_dir: str | Path | None
) -> tuple[Path, Path]:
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
    """Read and validate a tactile_zoo ``config.json``."""
    config_path = Path(config_path)
    try:
        cfg = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointFormatError(f"{config_path} is not valid JSON: {err}") from err
    for key in ("kind", "name", "kwargs"):
        if key not in cfg:
            raise CheckpointFormatError(
                f"{config_path} is not a tactile_zoo config: missing {key!r} "
                "(expected keys kind, name, kwargs)"
            )
    if cfg["kind"] not in _FACTORIES:
        raise CheckpointFormatError(
            f"{config_path}: unknown component kind {cfg['kind']!r}; known: {sorted(_FACTORIES)}"
        )
    return cfg


def from_pretrained(
    path_or_id: str | Path,
    *,
    revision: str | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
) -> nn.Module:
    """Build the component described by a saved ``config.json`` and load its weights.

    Args:
        path_or_id: A folder written by ``save_pretrained``, its ``model.safetensors`` file, or
            a hub repository id ``"org/name"``.
        revision: Hub revision (branch, tag or commit sha) to pin; ignored for local paths.
        strict: Refuse missing, unexpected or mis-shaped keys (default).
        cache_dir: Hugging Face cache folder (default: the standard one).
    """
    config_path, weights_path = _resolve_pretrained(
        path_or_id, revision=revision, cache_dir=cache_dir
    )
    cfg = read_config(config_path)
    module = _FACTORIES[cfg["kind"]](cfg["name"], dict(cfg["kwargs"]))
    load_state_dict_strict(
        module, load_file(str(weights_path), device="cpu"), strict=strict, source=str(weights_path)
    )
    logger.info("loaded %s %r from %s", cfg["kind"], cfg["name"], weights_path)
    return module


class PretrainedMixin:
    """``save_pretrained`` / ``from_pretrained`` and checkpoint key mapping for a component.

    Subclasses override :meth:`checkpoint_filter` to map an upstream state dict onto their own
    key names (like timm's ``checkpoint_filter_fn``), or :meth:`read_checkpoint` for
    multi-file layouts.
    """

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``config.json`` and ``model.safetensors`` to ``directory``; return it."""
        assert isinstance(self, nn.Module)
        cfg = dict(get_build_config(self))
        cfg["format_version"] = FORMAT_VERSION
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
        """Load a component saved by ``save_pretrained`` (see :func:`from_pretrained`)."""
        module = from_pretrained(path_or_id, revision=revision, strict=strict, cache_dir=cache_dir)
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
            saved = read_config(path / CONFIG_NAME)
            own = get_build_config(self)
            if saved["name"] != own["name"]:
                logger.warning(
                    "loading weights saved for %r into %r from %s", saved["name"], own["name"], path
                )
            state_dict = load_file(str(path / WEIGHTS_NAME), device="cpu")
        else:
            state_dict = self.read_checkpoint(path)
        load_state_dict_strict(self, state_dict, strict=strict, source=str(path))
        logger.info("loaded checkpoint %s into %s", path, type(self).__name__)
