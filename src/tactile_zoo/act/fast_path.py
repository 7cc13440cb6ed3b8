"""The path an eval-mode :class:`~tactile_zoo.act.ACTPolicy` serves its predictions on.

Default path: a policy in eval mode predicts with a cached deployment copy of itself (frozen
BatchNorms folded into their convolutions, channels-last weights: :mod:`.deploy`), built on the
first prediction and rebuilt whenever the weights change (``load_state_dict``, an optimizer step,
``.to(device)``: detected from every parameter's and buffer's storage address and version
counter) or ``train()`` is called. It is never served stale.

Self-check: on the first observation after a copy is (re)built, its action chunk is compared with
the plain fp32 path of the same weights. The deviation is the largest absolute difference over
the chunk in normalised action units (multiples of the dataset's action std). Beyond
:data:`SELF_CHECK_TOLERANCE` (1e-3 for fp32 copies, 1e-2 for bf16 / fp16) the policy serves the
plain fp32 path instead and logs a WARNING saying by how much and why. Copies from
``fused_for_inference()`` check themselves the same way against the policy they were made from.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from ..layers.patchify import bf16_patch_conv_broken
from .deploy import deployment_copy

#: An :class:`~tactile_zoo.act.ACTPolicy` (not imported: the policy module imports this one).
Policy = Any

logger = logging.getLogger(__name__)

#: Largest accepted deviation of a deployment copy's action chunk from the plain fp32 path, in
#: normalised action units, by the copy's compute dtype. fp32 copies differ by float rounding
#: only (~1e-6); bf16 keeps 8 mantissa bits (~4e-3 relative per op).
SELF_CHECK_TOLERANCE: dict[torch.dtype, float] = {
    torch.float32: 1e-3,
    torch.bfloat16: 1e-2,
    torch.float16: 1e-2,
}


def weight_fingerprint(policy: torch.nn.Module) -> tuple[int, ...]:
    """Storage address and version counter of every parameter and buffer of ``policy``.

    In-place updates (``load_state_dict``, optimizer steps, ``copy_``) bump a version counter;
    replaced tensors (``.to(device)``, ``param.data = ...``) change an address. Costs well under a
    millisecond for the study's policies (a few hundred tensors).
    """
    out: list[int] = []
    for tensor in (*policy.parameters(), *policy.buffers()):
        out.append(tensor.data_ptr())
        out.append(tensor._version if not tensor.is_inference() else -1)
    return tuple(out)


# Counts every registration of a submodule, parameter or buffer on any module of the process
# (attribute assignment, load_state_dict(assign=True)): a policy whose structure may have changed
# re-lists its tensors, one that has not only reads their addresses and versions.
_registrations = [0]


def _count_registration(module: nn.Module, name: str, value: object) -> None:
    del module, name, value
    _registrations[0] += 1


for _register in (
    nn.modules.module.register_module_module_registration_hook,
    nn.modules.module.register_module_parameter_registration_hook,
    nn.modules.module.register_module_buffer_registration_hook,
):
    _register(_count_registration)


class _WeightWatch:
    """:func:`weight_fingerprint` with the tensor list kept between calls (listing the
    tensors of a few hundred modules costs milliseconds; reading them, a fraction of one)."""

    def __init__(self) -> None:
        self.tensors: list[torch.Tensor] = []
        self.seen = -1

    def fingerprint(self, policy: nn.Module) -> tuple[int, ...]:
        if self.seen != _registrations[0]:
            self.tensors = [*policy.parameters(), *policy.buffers()]
            self.seen = _registrations[0]
        try:
            versions = tuple(t._version for t in self.tensors)
        except RuntimeError:  # an inference tensor (made under inference_mode) has no counter
            versions = tuple(t._version if not t.is_inference() else -1 for t in self.tensors)
        return (*versions, *(t.data_ptr() for t in self.tensors))


def deviation(fast: torch.Tensor, plain: torch.Tensor) -> float:
    """Largest ``|fast - plain|`` over a normalised action chunk ``(B, k, A)``; inf if not finite."""
    diff = (fast.float() - plain.float()).abs().max()
    return float(diff) if bool(torch.isfinite(diff)) else float("inf")


def _warn_fallback(what: str, dtype: torch.dtype, dev: float, tol: float) -> None:
    hint = ""
    if dtype == torch.bfloat16:
        hint = "; bf16 patchify convolutions on this CPU are " + (
            "WRONG (oneDNN bug)" if bf16_patch_conv_broken() else "correct"
        )
    logger.warning(
        "ACTPolicy self-check: the %s (dtype %s) deviates from the plain fp32 path by %.3g "
        "normalised action units on its first observation (tolerance %.0e); serving the plain "
        "fp32 path instead (correct, slower)%s",
        what,
        str(dtype).removeprefix("torch."),
        dev,
        tol,
        hint,
    )


class DefaultPath:
    """The cached deployment copy of one policy and what its self-check found."""

    def __init__(self) -> None:
        self.copy: Policy | None = None
        self.fingerprint: tuple[int, ...] | None = None
        #: ``"unchecked"`` until the first observation, then ``"fast"`` or ``"plain"``.
        self.status = "unchecked"
        self.last_deviation: float | None = None

        self._watch = _WeightWatch()

    def invalidate(self) -> None:
        """Drop the copy; the next eval-mode prediction rebuilds and rechecks it."""
        self.copy = None
        self.fingerprint = None
        self.status = "unchecked"
        self._watch = _WeightWatch()

    def predict(
        self, policy: Policy, batch: Mapping[str, torch.Tensor], state: torch.Tensor
    ) -> torch.Tensor:
        """Normalised chunk ``(B, k, A)`` of ``policy`` (eval mode) on the checked fast path."""
        fingerprint = self._watch.fingerprint(policy)
        if self.copy is None or fingerprint != self.fingerprint:
            with torch.inference_mode(False):
                self.copy = deployment_copy(policy)
            self.fingerprint = fingerprint
            self.status = "unchecked"
        if self.status == "fast":
            return self.copy._run(batch, state)[0]
        if self.status == "plain":
            return policy._run(batch, state)[0]
        plain = policy._run(batch, state)[0]
        fast = self.copy._run(batch, state)[0]
        self.last_deviation = dev = deviation(fast, plain)
        tol = SELF_CHECK_TOLERANCE[torch.float32]
        if dev <= tol:  # served from now on, this step included (same input, same action)
            self.status = "fast"
            logger.debug("ACTPolicy default path checked: deviation %.3g <= %.0e", dev, tol)
            return fast
        self.status = "plain"
        _warn_fallback("default deployment path", torch.float32, dev, tol)
        return plain


class ReferenceCheck:
    """Self-check of a ``fused_for_inference()`` copy against the policy it was made from.

    The reference is held until the copy's first observation, then dropped (check passed) or
    replaced by a plain snapshot of it that the copy serves from then on (check failed). If the
    reference's weights changed in between, the check cannot compare like with like: it is
    skipped with a WARNING.
    """

    def __init__(self, reference: Policy, dtype: torch.dtype) -> None:
        self.reference: Policy | None = reference
        self.fingerprint = weight_fingerprint(reference)
        self.dtype = dtype
        self.fallback: Policy | None = None
        self.last_deviation: float | None = None

    def invalidate(self) -> None:
        """Nothing to rebuild: a copy's weights are fixed (it refuses to train)."""

    def predict(
        self, policy: Policy, batch: Mapping[str, torch.Tensor], state: torch.Tensor
    ) -> torch.Tensor:
        """Normalised chunk ``(B, k, A)`` of the copy ``policy``, checked on the first call."""
        if self.fallback is not None:
            return self.fallback._run(batch, state)[0]
        reference, self.reference = self.reference, None
        if reference is None:
            return policy._run(batch, state)[0]
        fast = policy._run(batch, state)[0]
        if weight_fingerprint(reference) != self.fingerprint:
            logger.warning(
                "fused_for_inference copy: the policy it was made from changed its weights "
                "before the copy's first observation; self-check skipped (make the copy again "
                "after changing weights)"
            )
            return fast
        was_training = reference.training
        reference.eval()
        try:
            plain = reference._run(batch, state)[0]
        finally:
            reference.train(was_training)
        self.last_deviation = dev = deviation(fast, plain)
        tol = SELF_CHECK_TOLERANCE[self.dtype]
        if dev <= tol:
            logger.debug("fused_for_inference copy checked: deviation %.3g <= %.0e", dev, tol)
            return fast
        _warn_fallback("fused_for_inference copy", self.dtype, dev, tol)
        with torch.inference_mode(False):
            self.fallback = copy.deepcopy(reference).eval().requires_grad_(False)
        return plain


def fused_copy(
    policy: Policy, *, channels_last: bool = True, dtype: torch.dtype | None = None
) -> Policy:
    """``policy.fused_for_inference()``: a deployment copy of ``policy``, frozen BatchNorms
    folded into their convolutions, convolution weights in ``channels_last`` (oneDNN's fast
    layout on CPU), eval mode.

    Eval-mode predictions already run such an fp32 copy (the default path above); make one
    for explicit low precision.

    Args:
        channels_last: Store 4-D weights channels-last.
        dtype: ``torch.bfloat16`` (or ``torch.float16``) for the opt-in low-precision path:
            the copy keeps its convolution / linear / attention weights of the observation
            encoder and transformer encoder in ``dtype`` (cast once, not at every step as
            a plain autocast would) and runs that part under ``torch.autocast``; the
            decoder and action head stay fp32. ``None`` keeps fp32 everywhere.

    The copy checks its first chunk against ``policy``'s plain fp32 path (tolerance
    :data:`SELF_CHECK_TOLERANCE`: 1e-3 normalised units fp32, 1e-2 bf16 / fp16); beyond it,
    it logs a WARNING and serves a plain fp32 snapshot of ``policy``. It is for
    ``select_action`` / ``predict_action_chunk`` only (``forward`` and ``save_pretrained``
    refuse: its state dict is not the saved format).
    """
    fused = deployment_copy(policy, channels_last=channels_last, dtype=dtype)
    fused._default_path = ReferenceCheck(policy, dtype or torch.float32)
    return fused


class FastPathMixin(nn.Module):
    """What keeps :class:`~tactile_zoo.act.ACTPolicy`'s cached deployment copy current:
    ``train()`` and ``.to()`` / ``.half()`` / ``.cuda()`` drop it, copies and pickles start
    without it."""

    _default_path: DefaultPath | ReferenceCheck

    def fused_for_inference(
        self: Policy, *, channels_last: bool = True, dtype: torch.dtype | None = None
    ) -> Policy:
        """A checked deployment copy (folded BatchNorms, channels-last weights, opt-in bf16 /
        fp16) for ``select_action`` / ``predict_action_chunk`` only: :func:`fused_copy`."""
        return fused_copy(self, channels_last=channels_last, dtype=dtype)

    def train(self, mode: bool = True) -> FastPathMixin:
        """Switch modes (``nn.Module.train``); training mode drops the cached deployment copy."""
        if mode:
            self._default_path.invalidate()
        return super().train(mode)

    def _apply(self, fn: Any, recurse: bool = True) -> FastPathMixin:
        self._default_path.invalidate()  # the tensors are replaced
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call]

    def __getstate__(self) -> dict[str, Any]:
        state = dict(super().__getstate__())  # type: ignore[no-untyped-call]
        state["_default_path"] = DefaultPath()
        return state
