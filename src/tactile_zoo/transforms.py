"""Tactile preprocessing: raw uint8 sensor frames -> the tensor an encoder expects.

:func:`for_encoder` builds a :class:`TactilePipeline` from an encoder's
:class:`~tactile_zoo.protocols.InputSpec` alone. The same pipeline serves the dataset reader
(:meth:`TactilePipeline.process_sequence`, :meth:`TactilePipeline.process_at`) and the robot
(:meth:`TactilePipeline.stream`), so training and deployment see identical inputs.

Frames enter as ``uint8`` ``(B, H, W, 3)`` (or one ``(H, W, 3)`` frame) in the sensor's colour
order (``"BGR"`` from digit-interface and OpenCV, ``"RGB"`` otherwise) and leave as float32
``(B, C, H', W')``. The steps, in order, each skipped when the spec does not ask for it:

1. colour reorder to ``spec.color_order`` and scaling to ``[0, 1]`` (:class:`ToFloat`);
2. background subtraction ``clip((img - bg) / 255 + 0.5, 0, 1)`` in float (:class:`BackgroundSubtraction`);
3. rotate landscape frames to portrait (:class:`ToPortrait`);
4. centre-crop to the ``H / W`` aspect ratio ``spec.crop_aspect`` (:class:`CenterCropAspect`);
5. resize to ``spec.size`` (:class:`Resize`), or resize the shorter side to
   ``spec.resize_shorter`` and centre-crop ``spec.size`` (:class:`ResizeShorterCenterCrop`);
6. map ``[0, 1]`` to ``spec.value_range`` (:class:`RescaleRange`);
7. frame stacking ``[t, t - stride]`` along channels (:class:`FrameStack`), then the per-channel
   mean/std (:class:`Normalize`). Steps 1-6 act on each frame independently and the
   normalisation is per channel, so stacking before normalising gives the same result as the
   other order while keeping the stream's frame history in one place.

The background is the mean of the first ``num_background_frames`` (default 50) blank frames of a
sensor, as an ``(H, W, 3)`` float32 array in the sensor's colour order and in 0..255 units.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .protocols import ColorOrder, InputSpec, TactileEncoder

logger = logging.getLogger(__name__)

DEFAULT_NUM_BACKGROUND_FRAMES = 50
BACKGROUND_OFFSET = 0.5


# --------------------------------------------------------------------------- input helpers


def as_frame_batch(frames: torch.Tensor | np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` or ``(B, H, W, 3)`` uint8 frames (array or tensor) -> ``(B, H, W, 3)`` uint8 tensor."""
    x = torch.from_numpy(np.ascontiguousarray(frames)) if isinstance(frames, np.ndarray) else frames
    if not isinstance(x, torch.Tensor):
        raise TypeError(
            f"frames: expected a numpy array or torch.Tensor, got {type(frames).__name__}"
        )
    if x.dim() == 3:
        x = x[None]
    if x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f"frames: expected (H, W, 3) or (B, H, W, 3), got shape {tuple(x.shape)}")
    if x.dtype != torch.uint8:
        raise TypeError(f"frames: expected raw uint8 sensor frames, got dtype {x.dtype}")
    if x.shape[0] == 0:
        raise ValueError(f"frames: expected at least one frame, got shape {tuple(x.shape)}")
    return x


def _check_order(order: str) -> None:
    if order not in ("RGB", "BGR"):
        raise ValueError(f"colour order must be 'RGB' or 'BGR', got {order!r}")


def estimate_background(frames: Any, num_frames: int = DEFAULT_NUM_BACKGROUND_FRAMES) -> np.ndarray:
    """Mean of the first ``num_frames`` blank frames (all of them if fewer).

    Args:
        frames: ``(N, H, W, 3)`` uint8 frames of one sensor: a numpy array, a tensor or an h5py
            dataset (only the first ``num_frames`` are read).
        num_frames: How many leading frames to average (the study: 50).

    Returns:
        ``(H, W, 3)`` float32 in 0..255 units, in the frames' colour order.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    shape = getattr(frames, "shape", None)
    if shape is None or len(shape) != 4 or shape[-1] != 3:
        raise ValueError(f"frames: expected (N, H, W, 3) uint8 frames, got shape {shape}")
    if shape[0] == 0:
        raise ValueError("frames: cannot estimate a background from zero frames")
    head = frames[: min(num_frames, shape[0])]
    x = as_frame_batch(head.cpu().numpy() if isinstance(head, torch.Tensor) else np.asarray(head))
    # float64 sum: exact for any realistic count of uint8 frames.
    return (x.to(torch.float64).mean(dim=0)).to(torch.float32).numpy()


def _as_background(
    background: Any, hw: tuple[int, int], batch: int, device: torch.device
) -> torch.Tensor:
    """``(H, W, 3)`` or ``(B, H, W, 3)`` background (0..255, any real dtype) -> float32 ``(1|B, H, W, 3)``."""
    bg = (
        background
        if isinstance(background, torch.Tensor)
        else torch.as_tensor(np.asarray(background))
    )
    if bg.dtype == torch.bool or bg.is_complex():
        raise TypeError(f"background: expected real values in 0..255, got dtype {bg.dtype}")
    if bg.dim() == 3:
        bg = bg[None]
    if bg.dim() != 4 or bg.shape[-1] != 3 or tuple(bg.shape[1:3]) != tuple(hw):
        raise ValueError(
            f"background: expected shape ({hw[0]}, {hw[1]}, 3) (or (B, {hw[0]}, {hw[1]}, 3)) to "
            f"match the frames, got {tuple(bg.shape)}"
        )
    if bg.shape[0] not in (1, batch):
        raise ValueError(
            f"background: expected 1 or {batch} backgrounds for {batch} frames, got {bg.shape[0]}"
        )
    return bg.to(device=device, dtype=torch.float32)


# --------------------------------------------------------------------------- single steps


class ToFloat(nn.Module):
    """``(B, H, W, 3)`` uint8 -> ``(B, 3, H, W)`` float in ``[0, 1]``, reordered to ``target`` colours."""

    def __init__(self, source: ColorOrder, target: ColorOrder) -> None:
        super().__init__()
        for order in (source, target):
            _check_order(order)
        self.flip = source != target

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = as_frame_batch(frames)
        if self.flip:
            x = x.flip(-1)
        return x.permute(0, 3, 1, 2).float().div_(255.0)


class BackgroundSubtraction(nn.Module):
    """Sparsh's offset form ``clip((img - bg) / 255 + offset, 0, 1)``, computed in float.

    ``forward(frames: (B, H, W, 3) uint8, background: (H, W, 3) or (B, H, W, 3) float 0..255)``
    ``-> (B, 3, H, W)`` float in ``[0, 1]``, channels reordered from ``source`` to ``target``
    (the background is in the frames' order). A frame minus itself is the ``offset`` grey image;
    a pixel darker than the background stays below ``offset`` (no uint8 wrap-around).
    """

    def __init__(
        self,
        source: ColorOrder = "RGB",
        target: ColorOrder = "RGB",
        offset: float = BACKGROUND_OFFSET,
    ) -> None:
        super().__init__()
        for order in (source, target):
            _check_order(order)
        self.flip = source != target
        self.offset = float(offset)

    def forward(self, frames: torch.Tensor, background: Any) -> torch.Tensor:
        x = as_frame_batch(frames)
        bg = _as_background(background, (x.shape[1], x.shape[2]), x.shape[0], x.device)
        diff = (x.float() - bg).div_(255.0).add_(self.offset).clamp_(0.0, 1.0)
        if self.flip:
            diff = diff.flip(-1)
        return diff.permute(0, 3, 1, 2)


class ToPortrait(nn.Module):
    """Rotate landscape images (``W > H``) by 90 degrees counter-clockwise; portrait ones pass.

    ``(B, C, H, W) -> (B, C, max(H, W), min(H, W))``. DIGIT frames from digit-interface are
    already portrait (320 x 240), so this only matters for recordings stored landscape.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] > x.shape[-2]:
            return torch.rot90(x, k=1, dims=(-2, -1))
        return x


def _center_crop(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Centre crop ``(..., H, W) -> (..., h, w)`` with torchvision's rounding of the offsets."""
    h, w = x.shape[-2:]
    th, tw = size
    if th > h or tw > w:
        raise ValueError(f"centre crop: crop {size} larger than the image ({h}, {w})")
    top = int(round((h - th) / 2.0))
    left = int(round((w - tw) / 2.0))
    return x[..., top : top + th, left : left + tw]


class CenterCropAspect(nn.Module):
    """Largest centred crop with ``H / W == aspect`` (Sparsh: 4/3), ``(B, C, H, W) -> (B, C, h, w)``."""

    def __init__(self, aspect: float) -> None:
        super().__init__()
        if aspect <= 0:
            raise ValueError(f"CenterCropAspect: aspect must be positive, got {aspect}")
        self.aspect = float(aspect)

    def target_size(self, hw: tuple[int, int]) -> tuple[int, int]:
        """Crop size ``(h, w)`` for an image of ``hw = (H, W)`` pixels."""
        h, w = hw
        if h / w > self.aspect:
            return (min(h, int(round(w * self.aspect))), w)
        return (h, min(w, int(round(h / self.aspect))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _center_crop(x, self.target_size((x.shape[-2], x.shape[-1])))


class Resize(nn.Module):
    """Bilinear (antialiased) resize of ``(B, C, H, W)`` to ``size = (H', W')``."""

    def __init__(self, size: tuple[int, int]) -> None:
        super().__init__()
        self.size = (int(size[0]), int(size[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[-2:]) == self.size:
            return x
        return F.interpolate(
            x, size=self.size, mode="bilinear", align_corners=False, antialias=True
        )


class ResizeShorterCenterCrop(nn.Module):
    """torchvision ``Resize(shorter)`` + ``CenterCrop(size)`` (T3: 256 then 224), batched.

    The shorter side becomes ``shorter`` pixels and the longer ``int(shorter * long / short)``
    (torchvision's truncation); bilinear with antialiasing.
    """

    def __init__(self, shorter: int, size: tuple[int, int]) -> None:
        super().__init__()
        if shorter < max(size):
            raise ValueError(
                f"ResizeShorterCenterCrop: shorter side {shorter} is smaller than the crop {size}"
            )
        self.shorter = int(shorter)
        self.size = (int(size[0]), int(size[1]))

    def resized_hw(self, hw: tuple[int, int]) -> tuple[int, int]:
        """Size ``(H', W')`` after the shorter-side resize of an ``hw = (H, W)`` image."""
        h, w = hw
        if h <= w:
            return (self.shorter, int(self.shorter * w / h))
        return (int(self.shorter * h / w), self.shorter)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = Resize(self.resized_hw((x.shape[-2], x.shape[-1])))(x)
        return _center_crop(x, self.size)


class RescaleRange(nn.Module):
    """Map values from ``[0, 1]`` to ``value_range = (low, high)``."""

    def __init__(self, value_range: tuple[float, float]) -> None:
        super().__init__()
        self.low, self.high = float(value_range[0]), float(value_range[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (self.low, self.high) == (0.0, 1.0):
            return x
        return x * (self.high - self.low) + self.low


class Normalize(nn.Module):
    """Per-channel ``(x - mean) / std`` on ``(B, C, H, W)``."""

    def __init__(self, mean: Sequence[float], std: Sequence[float]) -> None:
        super().__init__()
        self.register_buffer(
            "mean", torch.tensor(mean, dtype=torch.float32).view(1, -1, 1, 1), persistent=False
        )
        self.register_buffer(
            "std", torch.tensor(std, dtype=torch.float32).view(1, -1, 1, 1), persistent=False
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.mean.shape[1]:
            raise ValueError(
                f"Normalize: expected {self.mean.shape[1]} channels, got shape {tuple(x.shape)}"
            )
        return (x - self.mean.to(x.device)) / self.std.to(x.device)


class FrameStack(nn.Module):
    """Stack each frame with the one ``stride`` frames earlier along channels: ``[t, t - stride]``.

    ``forward(x: (T, C, H, W)) -> (T, 2C, H, W)`` for a time-ordered sequence; the earlier index
    is clipped at the sequence start (``max(t - stride, 0)``), so the first frames pair with
    frame 0.
    """

    def __init__(self, stride: int) -> None:
        super().__init__()
        if stride < 1:
            raise ValueError(f"FrameStack: stride must be >= 1, got {stride}")
        self.stride = int(stride)

    def previous(self, t: torch.Tensor) -> torch.Tensor:
        """Indices ``max(t - stride, 0)`` of the frames stacked behind ``t``."""
        return (t - self.stride).clamp_(min=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = torch.arange(x.shape[0], device=x.device)
        return torch.cat([x, x[self.previous(t)]], dim=1)


class Pipeline(nn.Sequential):
    """A sequence of transforms applied in order (an ``nn.Sequential`` with a readable repr)."""


# --------------------------------------------------------------------------- the pipeline


def _frame_indices(t: int | Sequence[int] | np.ndarray | torch.Tensor, length: int) -> list[int]:
    if isinstance(t, bool):
        raise TypeError("t: expected an int or a sequence of ints, got bool")
    if isinstance(t, int | np.integer):
        idx = [int(t)]
    elif isinstance(t, torch.Tensor | np.ndarray):
        is_int = (
            not (t.is_floating_point() or t.is_complex() or t.dtype == torch.bool)
            if isinstance(t, torch.Tensor)
            else np.issubdtype(t.dtype, np.integer)
        )
        if t.ndim > 1 or not is_int:
            raise TypeError(
                f"t: expected a 1-D array of integer indices, got {t.dtype} {tuple(t.shape)}"
            )
        idx = [int(v) for v in t.reshape(-1).tolist()]
    else:
        idx = [int(v) for v in t]
    if not idx:
        raise ValueError("t: expected at least one frame index")
    bad = [i for i in idx if not 0 <= i < length]
    if bad:
        raise ValueError(f"t: frame indices must be in [0, {length}), got {bad[:10]}")
    return idx


class TactilePipeline(nn.Module):
    """Raw sensor frames -> model-ready tensors for one :class:`InputSpec`.

    Args:
        spec: What the encoder expects (see :func:`for_encoder`).
        color_order: Channel order of the incoming sensor frames (``"BGR"`` for digit-interface
            and OpenCV).
        num_background_frames: Blank frames averaged into the background.

    Calling the pipeline, ``pipeline(frames (B, H, W, 3) or (H, W, 3) uint8, background=None)``,
    treats the frames as independent samples and returns ``(B, C, H', W')``; for frame-stacking
    specs each frame is stacked with itself. Use :meth:`process_sequence`, :meth:`process_at` or
    :meth:`stream` for time-ordered data.
    """

    def __init__(
        self,
        spec: InputSpec,
        *,
        color_order: ColorOrder = "BGR",
        num_background_frames: int = DEFAULT_NUM_BACKGROUND_FRAMES,
    ) -> None:
        super().__init__()
        if not isinstance(spec, InputSpec):
            raise TypeError(f"spec: expected an InputSpec, got {type(spec).__name__}")
        _check_order(color_order)
        if num_background_frames < 1:
            raise ValueError(f"num_background_frames must be >= 1, got {num_background_frames}")
        copies = 2 if spec.frame_stride is not None else 1
        if spec.channels != 3 * copies:
            raise ValueError(
                f"InputSpec.channels = {spec.channels} cannot come from RGB sensor frames: expected "
                f"{3 * copies} ({copies} stacked frame(s) of 3 channels)"
            )
        self.spec = spec
        self.color_order: ColorOrder = color_order
        self.num_background_frames = int(num_background_frames)
        self.to_float = ToFloat(color_order, spec.color_order)
        self.subtract = (
            BackgroundSubtraction(color_order, spec.color_order) if spec.needs_background else None
        )
        geometry: list[nn.Module] = []
        if spec.portrait:
            geometry.append(ToPortrait())
        if spec.crop_aspect is not None:
            geometry.append(CenterCropAspect(spec.crop_aspect))
        if spec.resize_shorter is not None:
            geometry.append(ResizeShorterCenterCrop(spec.resize_shorter, spec.size))
        else:
            geometry.append(Resize(spec.size))
        geometry.append(RescaleRange(spec.value_range))
        self.per_frame = Pipeline(*geometry)
        self.stack = FrameStack(spec.frame_stride) if spec.frame_stride is not None else None
        self.normalize = (
            Normalize(spec.mean, spec.std)
            if spec.mean is not None and spec.std is not None
            else None
        )

    # ------------------------------------------------------------------ properties

    @property
    def needs_background(self) -> bool:
        """Whether frames are background-subtracted (a background must be available)."""
        return self.spec.needs_background

    @property
    def frame_stride(self) -> int | None:
        """Distance of the stacked earlier frame, or ``None`` for single-frame encoders."""
        return self.spec.frame_stride

    @property
    def output_shape(self) -> tuple[int, int, int]:
        """``(C, H', W')`` of each output sample."""
        return (self.spec.channels, *self.spec.size)

    # ------------------------------------------------------------------ building blocks

    def estimate_background(self, frames: Any) -> np.ndarray:
        """``(N, H, W, 3)`` uint8 -> ``(H, W, 3)`` float32 mean of the first ``num_background_frames``."""
        return estimate_background(frames, self.num_background_frames)

    def _require_background(self, background: Any, where: str) -> None:
        if self.needs_background and background is None:
            raise ValueError(
                f"{where}: this encoder's input_spec subtracts a per-sensor background; pass "
                "background=pipeline.estimate_background(blank_frames) (an (H, W, 3) mean of "
                f"{self.num_background_frames} blank frames in the sensor's colour order)"
            )

    def frames_to_model(self, frames: torch.Tensor | np.ndarray, background: Any) -> torch.Tensor:
        """Steps 1-6 on independent frames: ``(B, H, W, 3)`` uint8 -> ``(B, 3, H', W')`` float32.

        No stacking and no mean/std yet (see :meth:`finish`).
        """
        if self.subtract is not None:
            self._require_background(background, type(self).__name__)
            x = self.subtract(frames, background)
        else:
            x = self.to_float(frames)
        return self.per_frame(x)

    def finish(self, current: torch.Tensor, previous: torch.Tensor | None = None) -> torch.Tensor:
        """Stack ``[current, previous]`` (for stacking specs) and normalise: ``(B, 3, H', W') -> (B, C, H', W')``."""
        if self.stack is not None:
            current = torch.cat([current, current if previous is None else previous], dim=1)
        if self.normalize is not None:
            current = self.normalize(current)
        return current

    # ------------------------------------------------------------------ public entry points

    def forward(self, frames: torch.Tensor | np.ndarray, background: Any = None) -> torch.Tensor:
        """Independent frames ``(B, H, W, 3)`` or ``(H, W, 3)`` uint8 -> ``(B, C, H', W')`` float32.

        ``background``: ``(H, W, 3)`` (or one per frame, ``(B, H, W, 3)``) in 0..255 units and the
        frames' colour order; required when the spec subtracts a background, ignored otherwise.
        Stacking specs stack each frame with itself.
        """
        return self.finish(self.frames_to_model(frames, background))

    def process_sequence(
        self, frames: torch.Tensor | np.ndarray, background: Any = None
    ) -> torch.Tensor:
        """A time-ordered sequence ``(T, H, W, 3)`` uint8 -> ``(T, C, H', W')`` float32.

        ``background`` defaults to :meth:`estimate_background` of the sequence itself (its first
        ``num_background_frames`` frames are taken to be blank). With a frame stride ``s``,
        output ``t`` stacks frames ``[t, max(t - s, 0)]``.
        """
        x = as_frame_batch(frames)
        if self.needs_background and background is None:
            background = self.estimate_background(x)
        per_frame = self.frames_to_model(x, background)
        if self.stack is not None:
            per_frame = self.stack(per_frame)
        return per_frame if self.normalize is None else self.normalize(per_frame)

    def process_at(
        self,
        frames: Any,
        t: int | Sequence[int] | np.ndarray | torch.Tensor,
        background: Any = None,
    ) -> torch.Tensor:
        """Random access into a sequence: ``(len(t), C, H', W')`` float32 for frame indices ``t``.

        ``frames`` is any ``(T, H, W, 3)`` uint8 array-like supporting ``frames[list_of_ints]``
        (numpy array, tensor, h5py dataset); only frames ``t`` and ``max(t - s, 0)`` are read, in
        one increasing-index read. Output ``i`` equals ``process_sequence(frames, background)[t[i]]``.
        """
        shape = getattr(frames, "shape", None)
        if shape is None or len(shape) != 4 or shape[-1] != 3:
            raise ValueError(f"frames: expected (T, H, W, 3) uint8 frames, got shape {shape}")
        self._require_background(background, "process_at")
        idx = _frame_indices(t, int(shape[0]))
        current = torch.tensor(idx, dtype=torch.long)
        needed = set(idx)
        previous = None
        if self.stack is not None:
            previous = self.stack.previous(current.clone())
            needed.update(previous.tolist())
        # h5py needs increasing unique indices; one read of each frame, then gather.
        order = sorted(needed)
        raw = frames[order]
        raw = raw if isinstance(raw, torch.Tensor) else torch.as_tensor(np.asarray(raw))
        processed = self.frames_to_model(raw, background)
        position = torch.full((max(order) + 1,), -1, dtype=torch.long)
        position[torch.tensor(order)] = torch.arange(len(order))
        cur = processed[position[current]]
        prev = processed[position[previous]] if previous is not None else None
        return self.finish(cur, prev)

    def stream(self, background: Any = None) -> TactileStream:
        """A live stream for one sensor (see :class:`TactileStream`)."""
        return TactileStream(self, background=background)

    def extra_repr(self) -> str:
        return (
            f"color_order={self.color_order!r}, num_background_frames={self.num_background_frames}, "
            f"spec={self.spec}"
        )


class TactileStream:
    """Frame-by-frame preprocessing of one live sensor, identical to :meth:`TactilePipeline.process_sequence`.

    Feed ``num_background_frames`` blank frames with :meth:`add_blank` (or pass ``background=``),
    then call the stream on each new frame: ``stream(frame (H, W, 3) uint8) -> (1, C, H', W')``.
    For stacking specs the stream keeps the last ``stride`` processed frames; at the start of a
    stream the earliest frame repeats, as at the start of a recorded sequence.
    :meth:`reset` starts a new episode: history and accumulated blanks are cleared; a background
    passed at construction is kept.
    """

    def __init__(self, pipeline: TactilePipeline, background: Any = None) -> None:
        self.pipeline = pipeline
        self._fixed_background = (
            None if background is None else np.asarray(background, dtype=np.float32)
        )
        self._history: deque[torch.Tensor] = deque(maxlen=(pipeline.frame_stride or 0) + 1)
        self._blank_sum: torch.Tensor | None = None
        self._blank_count = 0
        self._background: np.ndarray | None = self._fixed_background

    def reset(self) -> None:
        """Forget the frame history and accumulated blank frames (start of a new episode)."""
        self._history.clear()
        self._blank_sum = None
        self._blank_count = 0
        self._background = self._fixed_background

    @property
    def num_blank(self) -> int:
        """Blank frames accumulated so far."""
        return self._blank_count

    @property
    def background(self) -> np.ndarray | None:
        """The ``(H, W, 3)`` float32 background in use, once known."""
        return self._background

    @property
    def ready(self) -> bool:
        """Whether frames can be processed (background known, or not needed)."""
        return not self.pipeline.needs_background or self._background is not None

    def add_blank(self, frame: torch.Tensor | np.ndarray) -> bool:
        """Accumulate one blank ``(H, W, 3)`` uint8 frame into the background; returns :attr:`ready`.

        Frames beyond ``num_background_frames`` are ignored, as is any frame once a fixed
        background was given.
        """
        x = as_frame_batch(frame)
        if x.shape[0] != 1:
            raise ValueError(f"add_blank: expected one (H, W, 3) frame, got shape {tuple(x.shape)}")
        if self._background is not None:
            return True
        if self._blank_sum is not None and self._blank_sum.shape != x.shape[1:]:
            raise ValueError(
                f"add_blank: frame shape {tuple(x.shape[1:])} differs from earlier blanks "
                f"{tuple(self._blank_sum.shape)}"
            )
        frame64 = x[0].to(torch.float64)
        self._blank_sum = frame64 if self._blank_sum is None else self._blank_sum + frame64
        self._blank_count += 1
        if self._blank_count >= self.pipeline.num_background_frames:
            self._background = (self._blank_sum / self._blank_count).to(torch.float32).numpy()
            logger.debug("stream background ready after %d blank frames", self._blank_count)
        return self.ready

    def __call__(self, frame: torch.Tensor | np.ndarray) -> torch.Tensor:
        """One new ``(H, W, 3)`` uint8 frame -> ``(1, C, H', W')`` float32."""
        if not self.ready:
            raise ValueError(
                f"stream not ready: add {self.pipeline.num_background_frames} blank frames with "
                f"add_blank() first (have {self._blank_count}) or create it with "
                "pipeline.stream(background=...)"
            )
        x = as_frame_batch(frame)
        if x.shape[0] != 1:
            raise ValueError(f"stream: expected one (H, W, 3) frame, got shape {tuple(x.shape)}")
        current = self.pipeline.frames_to_model(x, self._background)
        self._history.append(current)
        # deque(maxlen=stride + 1): its oldest entry is frame t - stride, or frame 0 early on.
        previous = self._history[0] if self.pipeline.stack is not None else None
        return self.pipeline.finish(current, previous)


# --------------------------------------------------------------------------- constructors


def for_spec(
    spec: InputSpec,
    *,
    color_order: ColorOrder = "BGR",
    num_background_frames: int = DEFAULT_NUM_BACKGROUND_FRAMES,
) -> TactilePipeline:
    """The preprocessing pipeline for ``spec`` and sensor frames in ``color_order``."""
    return TactilePipeline(
        spec, color_order=color_order, num_background_frames=num_background_frames
    )


def for_encoder(
    encoder_or_spec: TactileEncoder | InputSpec,
    *,
    color_order: ColorOrder = "BGR",
    num_background_frames: int = DEFAULT_NUM_BACKGROUND_FRAMES,
) -> TactilePipeline:
    """The preprocessing pipeline an encoder (or an :class:`InputSpec`) expects.

    Args:
        encoder_or_spec: A tactile encoder (its ``input_spec`` is used) or an ``InputSpec``.
        color_order: Channel order of the raw sensor frames (``"BGR"`` from digit-interface).
        num_background_frames: Blank frames averaged into each sensor's background.
    """
    spec = encoder_or_spec if isinstance(encoder_or_spec, InputSpec) else None
    if spec is None:
        spec = getattr(encoder_or_spec, "input_spec", None)
        if not isinstance(spec, InputSpec):
            raise TypeError(
                "for_encoder: expected a tactile encoder with an InputSpec input_spec, or an "
                f"InputSpec, got {type(encoder_or_spec).__name__}"
            )
    return for_spec(spec, color_order=color_order, num_background_frames=num_background_frames)


__all__ = [
    "BackgroundSubtraction",
    "CenterCropAspect",
    "FrameStack",
    "Normalize",
    "Pipeline",
    "RescaleRange",
    "Resize",
    "ResizeShorterCenterCrop",
    "TactilePipeline",
    "TactileStream",
    "ToFloat",
    "ToPortrait",
    "as_frame_batch",
    "estimate_background",
    "for_encoder",
    "for_spec",
]
