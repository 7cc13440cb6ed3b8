"""Typed contracts every tactile encoder and fusion layer satisfies.

The protocols are structural (``typing.Protocol``): any ``nn.Module`` that exposes the listed
members qualifies, whether or not it inherits from a tactile_zoo class. They are checked once,
when a component is built (:func:`check_encoder`, :func:`check_fusion`), never per forward.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import torch
from torch import nn

from .validation import check_positive_int

ColorOrder = Literal["RGB", "BGR"]


@dataclass(frozen=True)
class InputSpec:
    """What a tactile encoder expects as input after preprocessing.

    Attributes:
        channels: Number of input channels (3 for one RGB frame, 6 for Sparsh's stacked pair).
        size: Model input size ``(H, W)`` in pixels that the released weights were trained at.
        value_range: ``(low, high)`` range of pixel values *before* mean/std normalisation,
            e.g. ``(0.0, 1.0)``.
        mean: Per-channel mean subtracted after scaling to ``value_range``, or ``None``.
        std: Per-channel standard deviation divided after the mean, or ``None``.
        needs_background: Whether a per-sensor background (mean of blank frames) is subtracted
            before the encoder sees the frame.
        frame_stride: For encoders that stack two frames along channels, the distance in frames
            between them (``[t, t - frame_stride]``); ``None`` for single-frame encoders.
        color_order: Channel order the model was trained on (``"RGB"`` or ``"BGR"``).
        portrait: Rotate landscape frames (W > H) by 90 degrees to portrait first (Sparsh).
        crop_aspect: Centre-crop to this ``H / W`` aspect ratio before resizing to ``size``
            (Sparsh: 4/3), or ``None``.
        resize_shorter: Resize so the shorter side has this many pixels, then centre-crop to
            ``size`` (T3: 256 then 224), or ``None`` to resize straight to ``size``.
    """

    channels: int
    size: tuple[int, int]
    value_range: tuple[float, float] = (0.0, 1.0)
    mean: tuple[float, ...] | None = None
    std: tuple[float, ...] | None = None
    needs_background: bool = True
    frame_stride: int | None = None
    color_order: ColorOrder = "RGB"
    portrait: bool = False
    crop_aspect: float | None = None
    resize_shorter: int | None = None

    def __post_init__(self) -> None:
        check_positive_int(self.channels, "InputSpec.channels")
        if len(self.size) != 2 or min(self.size) <= 0:
            raise ValueError(f"InputSpec.size must be (H, W) with H, W > 0, got {self.size}")
        low, high = self.value_range
        if not low < high:
            raise ValueError(f"InputSpec.value_range must be (low, high), got {self.value_range}")
        for field_name in ("mean", "std"):
            stats = getattr(self, field_name)
            if stats is not None and len(stats) != self.channels:
                raise ValueError(
                    f"InputSpec.{field_name} needs {self.channels} values (one per channel), "
                    f"got {len(stats)}"
                )
        if self.std is not None and min(self.std) <= 0:
            raise ValueError(f"InputSpec.std must be positive, got {self.std}")
        if (self.mean is None) != (self.std is None):
            raise ValueError("InputSpec.mean and InputSpec.std must both be set or both be None")
        if self.frame_stride is not None and self.frame_stride < 1:
            raise ValueError(f"InputSpec.frame_stride must be >= 1, got {self.frame_stride}")
        if self.color_order not in ("RGB", "BGR"):
            raise ValueError(
                f"InputSpec.color_order must be 'RGB' or 'BGR', got {self.color_order!r}"
            )
        if self.crop_aspect is not None and self.crop_aspect <= 0:
            raise ValueError(f"InputSpec.crop_aspect must be positive, got {self.crop_aspect}")
        if self.resize_shorter is not None and self.resize_shorter < min(self.size):
            raise ValueError(
                f"InputSpec.resize_shorter ({self.resize_shorter}) must be >= the crop size {self.size}"
            )

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly form (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@runtime_checkable
class TactileEncoder(Protocol):
    """A module that turns a batch of preprocessed tactile frames into tokens.

    ``forward(x: (B, C, H, W) float) -> (B, N, D)`` with ``C == input_spec.channels`` and
    ``D == embed_dim``. The first ``num_prefix_tokens`` tokens are global tokens (CLS, register);
    the remaining ``h * w`` tokens, if ``token_grid((H, W))`` returns ``(h, w)``, are a row-major
    spatial grid.
    """

    embed_dim: int
    input_spec: InputSpec
    frozen_in_policy: bool
    num_prefix_tokens: int

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int] | None:
        """Spatial grid ``(h, w)`` of the tokens for an input of ``hw = (H, W)`` pixels."""
        ...

    def forward(self, x: torch.Tensor) -> torch.Tensor: ...

    # Calling the module runs ``forward`` (nn.Module's hooks); every nn.Module has it.
    def __call__(self, x: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class Fusion(Protocol):
    """A module that merges visual and tactile tokens into the sequence a policy consumes.

    ``forward(visual: (B, Nv, D), tactile: (B, Nt, Dt), gripper_closed: (B,) bool) -> (B, N, D)``
    with ``D == dim`` and ``Dt == tactile_dim``. The output is ordered ``[visual, tactile]`` and
    ``N == output_tokens(Nv, Nt)``.
    """

    dim: int
    tactile_dim: int
    uses_gripper_state: bool

    def output_tokens(self, num_visual: int, num_tactile: int) -> int:
        """Length ``N`` of the fused sequence for ``num_visual`` and ``num_tactile`` inputs."""
        ...

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor: ...

    def __call__(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor: ...


_ENCODER_MEMBERS = (
    "embed_dim",
    "input_spec",
    "frozen_in_policy",
    "num_prefix_tokens",
    "token_grid",
)
_FUSION_MEMBERS = ("dim", "tactile_dim", "uses_gripper_state", "output_tokens")


def _check_members(obj: object, name: str, protocol: str, members: tuple[str, ...]) -> Any:
    """``obj`` once it is an nn.Module with ``members``; typed ``Any`` because the members'
    types are what the caller checks next."""
    if not isinstance(obj, nn.Module):
        raise TypeError(f"{name} must be a torch.nn.Module, got {type(obj).__name__}")
    missing = [m for m in members if not hasattr(obj, m)]
    if missing:
        raise TypeError(
            f"{name} ({type(obj).__name__}) does not satisfy {protocol}: missing {missing}"
        )
    return obj


def check_encoder(obj: object, name: str = "encoder") -> TactileEncoder:
    """Verify once, at build time, that ``obj`` satisfies :class:`TactileEncoder`.

    Raises:
        TypeError: naming every missing member or wrongly typed attribute.
    """
    module = _check_members(obj, name, "TactileEncoder", _ENCODER_MEMBERS)
    if not isinstance(module.input_spec, InputSpec):
        raise TypeError(
            f"{name}.input_spec must be an InputSpec, got {type(module.input_spec).__name__}"
        )
    if not isinstance(module.embed_dim, int) or module.embed_dim <= 0:
        raise TypeError(f"{name}.embed_dim must be a positive int, got {module.embed_dim!r}")
    if not isinstance(module.num_prefix_tokens, int) or module.num_prefix_tokens < 0:
        raise TypeError(
            f"{name}.num_prefix_tokens must be an int >= 0, got {module.num_prefix_tokens!r}"
        )
    assert isinstance(obj, TactileEncoder)
    return obj


def check_fusion(obj: object, name: str = "fusion") -> Fusion:
    """Verify once, at build time, that ``obj`` satisfies :class:`Fusion`.

    Raises:
        TypeError: naming every missing member.
    """
    _check_members(obj, name, "Fusion", _FUSION_MEMBERS)
    for attr in ("dim", "tactile_dim"):
        value = getattr(obj, attr)
        if not isinstance(value, int) or value <= 0:
            raise TypeError(f"{name}.{attr} must be a positive int, got {value!r}")
    assert isinstance(obj, Fusion)
    return obj
