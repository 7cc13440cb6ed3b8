"""Our saved-folder format: ``save_pretrained`` / ``from_pretrained``.

A folder holds ``config.json`` (what to build: ``kind``, ``name`` and ``kwargs``) and
``model.safetensors`` (the state dict). It is read from a local folder, a local
``model.safetensors`` file (with ``config.json`` beside it) or a hub repository id, optionally
pinned to a revision. Upstream checkpoints go through each component's key mapping. Loading is
strict by default.

What a ``kind`` means and how a config becomes a module is :mod:`tactile_zoo.registry`'s
business. :class:`PretrainedMixin` saves what built a module (its :class:`Construction`, see
:mod:`.construction`) and hands configs it reads to the
builder the registry installs with :func:`set_config_builder`: hub sits below the registry and
never imports it.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors.torch import save_file
from torch import nn

from ..config_files import dataclass_hint
from ..constants import CONFIG_NAME, WEIGHTS_NAME
from .config_check import (
    CheckpointConfigError,
    check_fields,
    check_saved_identity,
    read_config,
    saved_config,
)
from .construction import _capturing, construction, to_jsonable
from .download import (
    HUB_PREFIX,
    WeightSource,
    hub_download,
    hub_repo_id,
    missing_path_message,
    resolve_weight_source,
)
from .state_dict import (
    CheckpointFormatError,
    CheckpointMismatchError,
    StateDict,
    load_state_dict_strict,
    read_safetensors,
    read_state_dict,
)

logger = logging.getLogger(__name__)

#: Version of the config.json layout written by :meth:`PretrainedMixin.save_pretrained`.
FORMAT_VERSION = 1

ModuleT = TypeVar("ModuleT", bound="PretrainedMixin")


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
    """The local ``(config.json, model.safetensors)`` of a saved folder, file or hub id.

    Which one ``path_or_id`` names is :func:`~tactile_zoo.hub.download.hub_repo_id`'s rule: a
    ``Path`` or a string that looks like a path is local and must exist; a hub id is
    ``"hf-hub:org/name"``, or ``"org/name"`` that is not a local path.

    Raises:
        FileNotFoundError: at once for a missing local path (naming close matches), or when a
            hub file cannot be had (see :func:`~tactile_zoo.hub.download.hub_download`).
    """
    repo = hub_repo_id(path_or_id)
    if repo is not None:
        try:
            config = hub_download(repo, CONFIG_NAME, revision=revision, cache_dir=cache_dir)
            weights = hub_download(repo, WEIGHTS_NAME, revision=revision, cache_dir=cache_dir)
        except FileNotFoundError as err:
            if str(path_or_id).startswith(HUB_PREFIX):
                raise
            raise FileNotFoundError(
                f"{path_or_id!r} is no local path, so it was read as a hub repository id: {err}"
            ) from err
    else:
        path = Path(path_or_id).expanduser()
        if path.is_dir():
            config, weights = path / CONFIG_NAME, path / WEIGHTS_NAME
        elif path.is_file():
            config, weights = path.parent / CONFIG_NAME, path
        else:
            raise FileNotFoundError(missing_path_message(path_or_id))
    for f in (config, weights):
        if not f.is_file():
            raise FileNotFoundError(
                f"{f} not found: a tactile_zoo checkpoint is a folder with {CONFIG_NAME} and "
                f"{WEIGHTS_NAME} (written by save_pretrained)"
            )
    return config, weights


def config_differences(module: nn.Module, saved: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """``(field, saved value, module's value)`` for every architecture or preprocessing
    setting where ``module`` differs from the module the ``config.json`` mapping ``saved``
    builds.

    Components with a dataclass ``config`` are compared field by field (defaults included, so
    ``img_size=224`` against a folder saved at 64 is found although the folder lists only its
    overrides): the saved one is built on the meta device, which allocates nothing. Others
    compare the constructor arguments both record.
    """
    ours = getattr(module, "config", None)
    if dataclasses.is_dataclass(ours) and not isinstance(ours, type):
        try:
            with torch.device("meta"):
                theirs = getattr(_installed_builder()(saved), "config", None)
            if type(theirs) is type(ours):
                a, b = to_jsonable(ours), to_jsonable(theirs)
                return [(k, b[k], a[k]) for k in a if a[k] != b[k]]
        except (TypeError, ValueError, KeyError, RuntimeError, NotImplementedError):
            pass  # a config this version cannot build on meta: compare the arguments below
    own = _own_config(module)
    if own is None:
        return []
    mine, stored = own["kwargs"], saved["kwargs"]
    return [
        (k, stored[k], mine[k]) for k in sorted(set(mine) & set(stored)) if mine[k] != stored[k]
    ]


def _own_config(module: nn.Module) -> dict[str, Any] | None:
    if not isinstance(module, PretrainedMixin):
        return None
    try:
        return module.pretrained_config()
    except (ValueError, TypeError):  # a class outside tactile_zoo, or unstorable arguments
        return None


def _check_saved_config(
    module: nn.Module, saved: Mapping[str, Any], source: str, strict: bool
) -> None:
    own = _own_config(module)
    if own is not None:
        check_saved_identity(saved, own["kind"], own["name"], source)
    differences = config_differences(module, saved)
    if not differences:
        return
    shown = "; ".join(f"{k}: folder {old!r}, this module {new!r}" for k, old, new in differences)
    message = (
        f"{source}: its {CONFIG_NAME} builds {saved['kind']} {saved['name']!r} differently from "
        f"the module being loaded ({shown}). A saved folder rebuilds from its own config: drop "
        "the contradicting argument (create_encoder, create_fusion and tactile_zoo.build read "
        "the folder's config) or pass the folder's value"
    )
    if strict:
        raise CheckpointConfigError(message)
    logger.warning("%s (loading anyway because strict=False)", message)


def _umask() -> int:
    try:  # Linux reports it without changing it; os.umask would briefly change it for all threads
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def module_from_saved(cfg: Mapping[str, Any], build: ConfigBuilder, config_path: Path) -> nn.Module:
    """``build(cfg)``, every way the config fails to build a :class:`CheckpointFormatError`
    naming ``config_path`` (an unknown field, a value of the wrong type, an unknown name).

    Errors about other files (a nested checkpoint that is missing, holds another component or
    does not match) pass through unchanged: they name their own file.
    """
    try:
        return build(cfg)
    except (CheckpointConfigError, CheckpointMismatchError, FileNotFoundError):
        raise
    except CheckpointFormatError as err:
        if str(config_path) in str(err):
            raise
        raise CheckpointFormatError(f"{config_path}: {err}") from err
    except (TypeError, ValueError, KeyError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        raise CheckpointFormatError(
            f"{config_path}: {cfg['kind']} {cfg['name']!r} cannot be built from this config: {msg}"
        ) from err


def load_pretrained(
    path_or_id: str | Path,
    build: ConfigBuilder,
    *,
    revision: str | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
    allow_non_finite: bool = False,
) -> nn.Module:
    """Read a saved folder (see :func:`resolve_pretrained`), ``build`` its config, load its weights.

    Raises:
        FileNotFoundError: no such folder, file or hub file.
        CheckpointFormatError: ``config.json`` is malformed, names no known component or holds
            a field of the wrong type; ``model.safetensors`` is truncated or not safetensors;
            a weight holds NaN/inf (unless ``allow_non_finite``). Each names the file.
        CheckpointMismatchError: ``strict`` and the weights do not match the built module.
    """
    config_path, weights_path = resolve_pretrained(
        path_or_id, revision=revision, cache_dir=cache_dir
    )
    cfg = read_config(config_path)
    module = module_from_saved(cfg, build, config_path)
    load_state_dict_strict(
        module,
        read_safetensors(weights_path),
        strict=strict,
        source=str(weights_path),
        allow_non_finite=allow_non_finite,
    )
    logger.info("loaded %s %r from %s", cfg["kind"], cfg["name"], weights_path)
    for part in module.modules():  # every component inside now holds saved weights too
        if isinstance(part, PretrainedMixin):
            part.weights_source = str(weights_path)
    return module


def init_kwargs(cls: type, kwargs: Mapping[str, Any], build: ConfigBuilder) -> dict[str, Any]:
    """Constructor arguments of ``cls`` from a class config's ``kwargs``: the inverse of
    :meth:`PretrainedMixin.pretrained_config` (dataclasses rebuilt from ``__init__``'s
    annotations, nested components through ``build``)."""
    out = {}
    for name, value in kwargs.items():
        if isinstance(value, Mapping) and set(value) == {COMPONENT_ARG}:
            value = build(value[COMPONENT_ARG])
        elif isinstance(value, Mapping) and (config_type := dataclass_hint(cls, name)):
            check_fields(config_type, value, f"kwargs.{name}")
            value = config_type(**value)
        out[name] = value
    return out


class PretrainedMixin:
    """``save_pretrained`` / ``from_pretrained`` and checkpoint key mapping for a component.

    Every subclass captures the call that made it (as huggingface_hub's ``ModelHubMixin``
    captures its constructor's arguments), so any instance can be saved: its :class:`Construction`
    is the constructor call, or the registry call that built it (:func:`record_construction`).
    Constructor arguments must be JSON values, dataclasses annotated as such in ``__init__``,
    or other components. Two hooks shape what a captured constructor call saves, as
    ``ModelHubMixin``'s do:

    - the class keyword ``saved_as=(kind, name)`` (``class ACTPolicy(PretrainedMixin, ...,
      saved_as=("act_policy", "act"))``) saves the call under a registered ``config.json``
      kind, whose factory rebuilds it, instead of the class path;
    - :meth:`_saved_kwargs` turns the captured arguments into ``config.json``'s ``kwargs``.

    Subclasses override :meth:`checkpoint_filter` to map an upstream state dict onto their own
    key names (like timm's ``checkpoint_filter_fn``), or :meth:`read_checkpoint` for
    multi-file layouts.
    """

    #: Where the weights came from (a file, folder or hub path), ``None`` while they are the
    #: random initialisation: the guard against training on a frozen random encoder reads it.
    weights_source: str | None = None

    #: The ``config.json`` ``(kind, name)`` a constructor call saves as (the ``saved_as``
    #: class keyword; ``None``: kind ``"class"`` and the class path).
    _saved_as: tuple[str, str] | None = None

    def __init_subclass__(cls, *, saved_as: tuple[str, str] | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if saved_as is not None:
            cls._saved_as = saved_as
        # Wrap the constructor the class uses, its own or one inherited from a non-mixin base;
        # one inherited from a capturing class already captures.
        if not getattr(cls.__init__, "_tz_captures", False):
            cls.__init__ = _capturing(cls.__init__)  # type: ignore[method-assign]

    def pretrained_config(self) -> dict[str, Any]:
        """What ``config.json`` stores, ``{kind, name, kwargs}``, from this module's
        :class:`Construction`: a registry call as it was made; a constructor call as the class's
        ``saved_as`` kind and name, or as ``{"kind": "class", "name": <class path>}``, its
        arguments through :meth:`_saved_kwargs`.

        Raises:
            ValueError: the class lives outside tactile_zoo or was called with ``*args``.
            TypeError: an argument cannot be stored as JSON.
        """
        made = construction(self)
        if made is not None and made.kind != "class":
            return {"kind": made.kind, "name": made.name, "kwargs": dict(made.kwargs)}
        cls = type(self)
        path = f"{cls.__module__}.{cls.__qualname__}"
        if cls._saved_as is None and (
            not cls.__module__.startswith("tactile_zoo.") or "<locals>" in path
        ):
            raise ValueError(
                f"{path} cannot be rebuilt from config.json: only tactile_zoo classes load by "
                "class path; register a builder (register_encoder, register_fusion) instead"
            )
        args, kwargs = (made.args, made.kwargs) if made is not None else ((), {})
        bound = inspect.signature(cls.__init__).bind(self, *args, **kwargs)
        arguments: dict[str, Any] = {}
        for name, value in list(bound.arguments.items())[1:]:
            kind = bound.signature.parameters[name].kind
            if kind is inspect.Parameter.VAR_POSITIONAL:
                raise ValueError(f"{path}: *{name} arguments cannot be stored in config.json")
            arguments.update(value if kind is inspect.Parameter.VAR_KEYWORD else {name: value})
        saved_kind, saved_name = cls._saved_as or ("class", path)
        return {"kind": saved_kind, "name": saved_name, "kwargs": self._saved_kwargs(arguments)}

    def _saved_kwargs(self, arguments: Mapping[str, Any]) -> dict[str, Any]:
        """Hook: ``config.json``'s ``kwargs`` from the captured constructor arguments (those
        the call passed, by name). By default each is stored as it came: a component as its own
        config, an annotated dataclass as its fields, any other as JSON."""
        return {name: self._store_arg(type(self), name, v) for name, v in arguments.items()}

    @staticmethod
    def _store_arg(cls: type, name: str, value: Any) -> Any:
        if isinstance(value, PretrainedMixin):
            return {COMPONENT_ARG: value.pretrained_config()}
        if dataclasses.is_dataclass(value) and dataclass_hint(cls, name) is not type(value):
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
        # safetensors writes through a private temporary file (mode 0600): give the weights the
        # mode of any other file the user writes, so a shared run folder is readable.
        os.chmod(directory / WEIGHTS_NAME, 0o666 & ~_umask())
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
        allow_non_finite: bool = False,
    ) -> ModuleT:
        """Load a component saved by ``save_pretrained`` (see :func:`load_pretrained`).

        ``allow_non_finite`` loads weights holding NaN/inf, which are refused by default.

        Raises:
            TypeError: the folder holds another class of component.
            CheckpointFormatError: a damaged or malformed file (see :func:`load_pretrained`).
        """
        # object: an nn.Module that is (checked here) also the mixin subclass ``cls``.
        module: object = load_pretrained(
            path_or_id,
            _installed_builder(),
            revision=revision,
            strict=strict,
            cache_dir=cache_dir,
            allow_non_finite=allow_non_finite,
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

    def load_checkpoint(
        self, path: str | Path, *, strict: bool = True, allow_non_finite: bool = False
    ) -> None:
        """Load a checkpoint: our own saved folder, or an upstream file through the key mapping.

        A folder from ``save_pretrained`` (or its ``model.safetensors``) must hold this very
        component: another kind or name (a ``clip_t`` fusion loaded into ``clip_r``) raises, and
        so does a configuration that differs from the folder's (``img_size`` 224 against a
        folder saved at 64), because such weights often load without any key mismatch.

        Raises:
            FileNotFoundError: ``path`` does not exist.
            CheckpointConfigError: the folder holds another component or configuration (with
                ``strict=False`` a configuration difference is only logged).
            CheckpointMismatchError: ``strict`` and the keys or shapes do not match.
            CheckpointFormatError: a damaged file, or NaN/inf weights and not
                ``allow_non_finite``.
        """
        assert isinstance(self, nn.Module)
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"checkpoint not found: {path}")
        saved = saved_config(path)
        if saved is not None:
            _check_saved_config(self, saved, str(path), strict)
            weights = path / WEIGHTS_NAME if path.is_dir() else path
            state_dict = read_safetensors(weights)
        else:
            state_dict = self.read_checkpoint(path)
        load_state_dict_strict(
            self, state_dict, strict=strict, source=str(path), allow_non_finite=allow_non_finite
        )
        for part in self.modules():
            if isinstance(part, PretrainedMixin):
                part.weights_source = str(path)
        logger.info("loaded checkpoint %s into %s", path, type(self).__name__)

    def load_released(
        self, source: WeightSource, *, strict: bool = True, cache_dir: str | Path | None = None
    ) -> Path:
        """Fetch (or find in the cache) released weights and :meth:`load_checkpoint` them:
        the one path of a registered component's ``pretrained=True`` and of the camera CNN's
        ImageNet weights. Returns the local file or folder loaded.

        Raises:
            FileNotFoundError: a file is neither cached nor reachable (naming the repository,
                file and revision and how to place it in the cache).
            CheckpointMismatchError, CheckpointFormatError: as :meth:`load_checkpoint`.
        """
        path = resolve_weight_source(source, cache_dir=cache_dir)
        logger.info("resolved %s -> %s", source.describe(), path)
        self.load_checkpoint(path, strict=strict)
        return path
