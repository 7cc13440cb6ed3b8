"""Name -> builder registries for tactile encoders and fusion layers, in the style of timm.

A component module registers a builder with a decorator::

    @register_encoder("resnet18", weights=WeightSource(...), licence="BSD-3-Clause")
    def resnet18(**overrides) -> ResNetEncoder: ...

and users build it by name with :func:`create_encoder` / :func:`create_fusion`.
"""

from __future__ import annotations

import difflib
import fnmatch
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from torch import nn

from .hub import (
    PretrainedMixin,
    WeightSource,
    register_factory,
    resolve_weight_source,
    set_build_config,
)
from .protocols import Fusion, TactileEncoder, check_encoder, check_fusion

logger = logging.getLogger(__name__)

BuilderT = TypeVar("BuilderT", bound=Callable[..., nn.Module])


@dataclass(frozen=True)
class Entry:
    """One registered component.

    Attributes:
        name: Registry name.
        builder: Callable taking keyword overrides and returning the module.
        weights: Default released weights for ``pretrained=True``, or ``None``.
        licence: Licence of the released weights (or of the architecture when none exist).
        summary: One line shown by ``tactile-zoo list``.
        no_weights_hint: For components without hub weights, what ``pretrained=True`` should tell
            the user instead (e.g. where the upstream checkpoint lives and how to pass it).
    """

    name: str
    builder: Callable[..., nn.Module]
    weights: WeightSource | None
    licence: str
    summary: str
    no_weights_hint: str | None = None


class Registry:
    """A set of uniquely named builders of one kind (``"encoder"`` or ``"fusion"``)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def register(
        self,
        name: str,
        *,
        weights: WeightSource | None = None,
        licence: str | None = None,
        summary: str | None = None,
        no_weights_hint: str | None = None,
    ) -> Callable[[BuilderT], BuilderT]:
        """Decorator registering a builder under ``name``; a name can be registered once."""

        def decorator(builder: BuilderT) -> BuilderT:
            if name in self._entries:
                raise ValueError(
                    f"{self.kind} {name!r} is already registered "
                    f"(by {self._entries[name].builder.__module__})"
                )
            doc = (builder.__doc__ or "").strip().splitlines()
            self._entries[name] = Entry(
                name=name,
                builder=builder,
                weights=weights,
                licence=licence or (weights.licence if weights else "unknown"),
                summary=summary or (doc[0] if doc else ""),
                no_weights_hint=no_weights_hint,
            )
            return builder

        return decorator

    def names(self, pattern: str = "*") -> list[str]:
        """Sorted names matching the fnmatch ``pattern`` (e.g. ``"sp*"``)."""
        return sorted(n for n in self._entries if fnmatch.fnmatchcase(n, pattern))

    def get(self, name: str) -> Entry:
        """The entry for ``name``; an unknown name raises ``KeyError`` listing close matches."""
        try:
            return self._entries[name]
        except KeyError:
            close = difflib.get_close_matches(name, self._entries, n=5, cutoff=0.4)
            close += [n for n in self.names(f"{name}*") if n not in close]
            hint = f" Did you mean: {', '.join(close)}?" if close else ""
            raise KeyError(
                f"unknown {self.kind} {name!r}.{hint} Registered: {', '.join(self.names())}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries


ENCODERS = Registry("encoder")
FUSIONS = Registry("fusion")

register_encoder = ENCODERS.register
register_fusion = FUSIONS.register


def list_encoders(pattern: str = "*") -> list[str]:
    """Registered tactile encoder names matching the fnmatch ``pattern``, sorted."""
    return ENCODERS.names(pattern)


def list_fusions(pattern: str = "*") -> list[str]:
    """Registered fusion names matching the fnmatch ``pattern``, sorted."""
    return FUSIONS.names(pattern)


def create_encoder(
    name: str,
    *,
    pretrained: bool = False,
    checkpoint: str | Path | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
    **overrides: Any,
) -> TactileEncoder:
    """Build a registered tactile encoder.

    Args:
        name: Registry name (see :func:`list_encoders`).
        pretrained: Load the released weights of this variant through the Hugging Face hub
            (works offline from the cache).
        checkpoint: Load weights from a local path instead: a folder from ``save_pretrained``,
            or an upstream checkpoint in the layout the encoder documents.
        strict: Refuse missing, unexpected or mis-shaped keys (default).
        cache_dir: Hugging Face cache folder for ``pretrained=True``.
        **overrides: Architecture arguments of the encoder's config.

    Raises:
        KeyError: unknown ``name``.
        ValueError: both ``pretrained`` and ``checkpoint`` given, or no released weights.
    """
    entry = ENCODERS.get(name)
    if pretrained and checkpoint is not None:
        raise ValueError("pass either pretrained=True or checkpoint=..., not both")
    model = entry.builder(**overrides)
    check_encoder(model, name)
    set_build_config(model, "encoder", name, overrides)
    _load_weights(model, entry, pretrained, checkpoint, strict, cache_dir)
    return model


def create_fusion(name: str, **kwargs: Any) -> Fusion:
    """Build a registered fusion layer; ``kwargs`` go to its builder (``dim``, ``tactile_dim``, ...).

    Raises:
        KeyError: unknown ``name``.
    """
    entry = FUSIONS.get(name)
    checkpoint = kwargs.pop("checkpoint", None)
    model = entry.builder(**kwargs)
    check_fusion(model, name)
    set_build_config(model, "fusion", name, kwargs)
    _load_weights(model, entry, False, checkpoint, True, None)
    return model


def _load_weights(
    model: nn.Module,
    entry: Entry,
    pretrained: bool,
    checkpoint: str | Path | None,
    strict: bool,
    cache_dir: str | Path | None,
) -> None:
    if not pretrained and checkpoint is None:
        return
    if not isinstance(model, PretrainedMixin):
        raise TypeError(f"{entry.name} ({type(model).__name__}) cannot load checkpoints")
    if pretrained:
        if entry.weights is None:
            raise ValueError(
                f"{entry.name} has no released weights on the hub: "
                + (entry.no_weights_hint or "train or pretrain it and pass checkpoint=<folder>")
            )
        checkpoint = resolve_weight_source(entry.weights, cache_dir=cache_dir)
        logger.info(
            "resolved %s weights %s -> %s", entry.name, entry.weights.describe(), checkpoint
        )
    assert checkpoint is not None
    model.load_checkpoint(checkpoint, strict=strict)


register_factory("encoder", lambda name, kwargs: create_encoder(name, **kwargs))
register_factory("fusion", lambda name, kwargs: create_fusion(name, **kwargs))
