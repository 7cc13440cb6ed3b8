"""Two-view augmentation with recorded geometry, and the correspondence between two views.

SARL's spatial losses compare feature maps of two augmented views of the same frame at the
same *physical* location. Each view therefore records where it came from: the
``RandomResizedCrop`` box ``(top, left, h, w)`` in the original frame, whether it was flipped
horizontally, the original size and the square view size (:class:`ViewMeta`).
:func:`correspondence_grid` maps feature-cell centres of a source view into the other view as a
``grid_sample`` grid; :func:`region_correspondence` maps the centres of an ``S x S`` region
partition to region indices of the other view.

Coordinates are continuous pixel coordinates: pixel ``i`` covers ``[i, i + 1)``, so a feature
cell ``k`` of an ``H``-cell map over a ``V``-pixel view has its centre at ``(k + 0.5) V / H``.
A grid value of -1 / +1 is the left / right edge of the target map (``align_corners=False``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch
import torchvision.transforms.v2.functional as TF
from torch import nn
from torch.nn import functional as F

from ..validation import check_images

_META_FIELDS = (
    "orig_h",
    "orig_w",
    "crop_top",
    "crop_left",
    "crop_h",
    "crop_w",
    "flip",
    "view_size",
)


@dataclass
class ViewMeta:
    """Geometry of a batch of augmented views; every field is a ``(B,)`` float32 tensor.

    Attributes:
        orig_h: Height of the original frame in pixels.
        orig_w: Width of the original frame in pixels.
        crop_top: Top row of the crop box in the original frame (pixels).
        crop_left: Left column of the crop box (pixels).
        crop_h: Crop box height (pixels).
        crop_w: Crop box width (pixels).
        flip: 1.0 where the view was flipped horizontally after cropping, else 0.0.
        view_size: Side of the square view the crop was resized to (pixels).
    """

    orig_h: torch.Tensor
    orig_w: torch.Tensor
    crop_top: torch.Tensor
    crop_left: torch.Tensor
    crop_h: torch.Tensor
    crop_w: torch.Tensor
    flip: torch.Tensor
    view_size: torch.Tensor

    def __post_init__(self) -> None:
        sizes = {tuple(getattr(self, f.name).shape) for f in fields(self)}
        if len(sizes) != 1 or len(next(iter(sizes))) != 1:
            raise ValueError(
                f"ViewMeta: every field must be a (B,) tensor of one size, got {sizes}"
            )

    def __len__(self) -> int:
        return int(self.crop_top.shape[0])

    @classmethod
    def from_dict(cls, meta: dict[str, torch.Tensor]) -> ViewMeta:
        """From the upstream dictionary layout (keys as the field names)."""
        missing = [k for k in _META_FIELDS if k not in meta]
        if missing:
            raise ValueError(
                f"view metadata: missing keys {missing} (expected {list(_META_FIELDS)})"
            )
        return cls(
            **{k: torch.as_tensor(meta[k], dtype=torch.float32).reshape(-1) for k in _META_FIELDS}
        )

    def to_dict(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k) for k in _META_FIELDS}

    def to(self, device: torch.device | str) -> ViewMeta:
        return ViewMeta(
            **{k: v.to(device=device, dtype=torch.float32) for k, v in self.to_dict().items()}
        )

    def __getitem__(self, index: slice | torch.Tensor) -> ViewMeta:
        return ViewMeta(**{k: v[index] for k, v in self.to_dict().items()})

    @staticmethod
    def cat(metas: Sequence[ViewMeta]) -> ViewMeta:
        return ViewMeta(**{k: torch.cat([getattr(m, k) for m in metas]) for k in _META_FIELDS})


def _source_to_target(
    y: torch.Tensor, x: torch.Tensor, source: ViewMeta, target: ViewMeta
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map source-view pixel coordinates ``(B, ...)`` to target-view pixel coordinates."""
    shape = (-1,) + (1,) * (y.dim() - 1)

    def col(t: torch.Tensor) -> torch.Tensor:
        return t.view(shape)

    vs, vt = col(source.view_size), col(target.view_size)
    # Undo the source flip, then view -> original frame through the crop box.
    x = torch.where(col(source.flip) > 0.5, vs - x, x)
    y_orig = col(source.crop_top) + y * col(source.crop_h) / vs
    x_orig = col(source.crop_left) + x * col(source.crop_w) / vs
    # Original frame -> target view, then apply the target flip.
    y_t = (y_orig - col(target.crop_top)) * vt / col(target.crop_h)
    x_t = (x_orig - col(target.crop_left)) * vt / col(target.crop_w)
    x_t = torch.where(col(target.flip) > 0.5, vt - x_t, x_t)
    return y_t, x_t


def _inside(y: torch.Tensor, x: torch.Tensor, target: ViewMeta) -> torch.Tensor:
    # SARL's validity test keeps points up to V - 1 (not V) from the origin of the target view.
    vt = target.view_size.view((-1,) + (1,) * (y.dim() - 1))
    return (x >= 0.0) & (x <= vt - 1.0) & (y >= 0.0) & (y <= vt - 1.0)


def correspondence_grid(
    source: ViewMeta, target: ViewMeta, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each cell of a source feature map lies in the target view.

    Args:
        source: Geometry of the source views ``(B,)``.
        target: Geometry of the target views ``(B,)`` (same frames, other augmentation).
        height: Rows ``H`` of the source feature map.
        width: Columns ``W`` of the source feature map.

    Returns:
        ``grid (B, H, W, 2)`` of ``(x, y)`` in ``[-1, 1]`` target coordinates for
        ``F.grid_sample(target_map, grid, align_corners=False)``, and ``mask (B, 1, H, W)`` float,
        1 where the cell centre falls inside the target view.
    """
    if len(source) != len(target):
        raise ValueError(
            f"source/target metadata: batch sizes differ ({len(source)} vs {len(target)})"
        )
    device = source.crop_top.device
    ys = (torch.arange(height, device=device, dtype=torch.float32) + 0.5)[None, :, None]
    xs = (torch.arange(width, device=device, dtype=torch.float32) + 0.5)[None, None, :]
    vs = source.view_size.view(-1, 1, 1)
    y = (ys * vs / height).expand(len(source), height, width)
    x = (xs * vs / width).expand(len(source), height, width)
    y_t, x_t = _source_to_target(y, x, source, target)
    valid = _inside(y_t, x_t, target)
    vt = target.view_size.view(-1, 1, 1)
    grid = torch.stack([2.0 * x_t / vt - 1.0, 2.0 * y_t / vt - 1.0], dim=-1)
    return grid, valid.float().unsqueeze(1)


def region_correspondence(
    source: ViewMeta, target: ViewMeta, regions: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map the centres of an ``S x S`` region partition of each source view to target regions.

    Returns:
        ``indices (B, S * S)`` int64 row-major target region of each source region, and
        ``valid (B, S * S)`` bool, whether the source centre falls inside the target view.
    """
    if len(source) != len(target):
        raise ValueError(
            f"source/target metadata: batch sizes differ ({len(source)} vs {len(target)})"
        )
    s = regions
    device = source.crop_top.device
    idx = torch.arange(s, device=device, dtype=torch.float32) + 0.5
    cy, cx = torch.meshgrid(idx, idx, indexing="ij")
    vs = source.view_size.view(-1, 1)
    y = cy.reshape(1, -1) * vs / s
    x = cx.reshape(1, -1) * vs / s
    y_t, x_t = _source_to_target(y, x, source, target)
    valid = _inside(y_t, x_t, target)
    vt = target.view_size.view(-1, 1)
    # Truncation toward zero, as SARL's .long(); only in-view (non-negative) points are used.
    ry = (y_t / vt * s).long().clamp(0, s - 1)
    rx = (x_t / vt * s).long().clamp(0, s - 1)
    return ry * s + rx, valid


# --------------------------------------------------------------------------- augmentation


@dataclass
class ViewAugmentConfig:
    """SARL's view recipe (REFERENCE section 2).

    Attributes:
        size: Side of the square output view (pixels).
        scale: ``RandomResizedCrop`` area range relative to the frame.
        ratio: ``RandomResizedCrop`` aspect-ratio (w / h) range.
        hflip_p: Probability of a horizontal flip.
        jitter: ColorJitter ``(brightness, contrast, saturation, hue)``.
        jitter_p: Probability of applying the colour jitter.
        gray_p: Probability of converting to (3-channel) grayscale.
        blur_sigma: Gaussian blur sigma range (always applied; kernel = odd ``int(0.1 size)``).
        mean: Per-channel mean of the final normalisation.
        std: Per-channel std of the final normalisation.
    """

    size: int = 224
    scale: tuple[float, float] = (0.2, 1.0)
    ratio: tuple[float, float] = (3.0 / 4.0, 4.0 / 3.0)
    hflip_p: float = 0.5
    jitter: tuple[float, float, float, float] = (0.4, 0.4, 0.2, 0.1)
    jitter_p: float = 0.8
    gray_p: float = 0.2
    blur_sigma: tuple[float, float] = (0.1, 2.0)
    mean: tuple[float, ...] = (0.5, 0.5, 0.5)
    std: tuple[float, ...] = (0.5, 0.5, 0.5)

    @property
    def blur_kernel(self) -> int:
        k = int(0.1 * self.size)
        return k + 1 if k % 2 == 0 else k


def _uniform(g: torch.Generator, low: float, high: float) -> float:
    return low + (high - low) * float(torch.rand((), generator=g))


def sample_crop_box(
    height: int,
    width: int,
    scale: tuple[float, float],
    ratio: tuple[float, float],
    g: torch.Generator,
) -> tuple[int, int, int, int]:
    """``RandomResizedCrop`` box ``(top, left, h, w)`` in integer pixels.

    Ten tries of a random area fraction in ``scale`` and log-uniform aspect ratio in ``ratio``;
    if none fits, the largest centred box with the ratio clamped into ``ratio``.
    """
    area = height * width
    log_lo, log_hi = math.log(ratio[0]), math.log(ratio[1])
    for _ in range(10):
        target = area * _uniform(g, *scale)
        aspect = math.exp(_uniform(g, log_lo, log_hi))
        w = int(round(math.sqrt(target * aspect)))
        h = int(round(math.sqrt(target / aspect)))
        if 0 < w <= width and 0 < h <= height:
            top = int(torch.randint(0, height - h + 1, (), generator=g))
            left = int(torch.randint(0, width - w + 1, (), generator=g))
            return top, left, h, w
    in_ratio = width / height
    if in_ratio < ratio[0]:
        w, h = width, int(round(width / ratio[0]))
    elif in_ratio > ratio[1]:
        h, w = height, int(round(height * ratio[1]))
    else:
        w, h = width, height
    return (height - h) // 2, (width - w) // 2, h, w


class TwoViewAugment(nn.Module):
    """Two independently augmented square views of each frame, with their geometry.

    ``forward(frames: (B, 3, H, W) float in [0, 1], RGB) -> (view1, view2, meta1, meta2)`` with
    views ``(B, 3, size, size)`` normalised by ``mean``/``std``, and :class:`ViewMeta` of
    ``(B,)`` fields. Per view: RandomResizedCrop (bilinear, antialiased), horizontal flip,
    ColorJitter with probability ``jitter_p`` (brightness, contrast, saturation, hue in random
    order), grayscale with probability ``gray_p``, Gaussian blur, normalisation. Randomness comes
    from ``generator`` when given (reproducible runs and exact resume), else from torch's global
    generator.
    """

    mean: torch.Tensor  # (1, 3, 1, 1) buffers
    std: torch.Tensor

    def __init__(self, config: ViewAugmentConfig | None = None) -> None:
        super().__init__()
        self.config = config or ViewAugmentConfig()
        self.register_buffer(
            "mean",
            torch.tensor(self.config.mean, dtype=torch.float32).view(1, -1, 1, 1),
            persistent=False,
        )
        self.register_buffer(
            "std",
            torch.tensor(self.config.std, dtype=torch.float32).view(1, -1, 1, 1),
            persistent=False,
        )

    def _one_view(self, img: torch.Tensor, g: torch.Generator) -> tuple[torch.Tensor, list[float]]:
        cfg = self.config
        _, h0, w0 = img.shape
        top, left, h, w = sample_crop_box(h0, w0, cfg.scale, cfg.ratio, g)
        v = F.interpolate(
            img[None, :, top : top + h, left : left + w],
            size=(cfg.size, cfg.size),
            mode="bilinear",
            align_corners=False,
            antialias=True,
        )[0].clamp_(0.0, 1.0)
        flip = float(torch.rand((), generator=g)) < cfg.hflip_p
        if flip:
            v = v.flip(-1)
        if float(torch.rand((), generator=g)) < cfg.jitter_p:
            b, c, s, hue = cfg.jitter
            for op in torch.randperm(4, generator=g).tolist():
                if op == 0 and b > 0:
                    v = TF.adjust_brightness(v, _uniform(g, max(0.0, 1 - b), 1 + b))
                elif op == 1 and c > 0:
                    v = TF.adjust_contrast(v, _uniform(g, max(0.0, 1 - c), 1 + c))
                elif op == 2 and s > 0:
                    v = TF.adjust_saturation(v, _uniform(g, max(0.0, 1 - s), 1 + s))
                elif op == 3 and hue > 0:
                    v = TF.adjust_hue(v, _uniform(g, -hue, hue))
        if float(torch.rand((), generator=g)) < cfg.gray_p:
            v = TF.rgb_to_grayscale(v, num_output_channels=3)
        sigma = _uniform(g, *cfg.blur_sigma)
        v = TF.gaussian_blur(v, [cfg.blur_kernel, cfg.blur_kernel], [sigma, sigma])
        meta = [
            float(h0),
            float(w0),
            float(top),
            float(left),
            float(h),
            float(w),
            float(flip),
            float(cfg.size),
        ]
        return v, meta

    def view(
        self, frames: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, ViewMeta]:
        """One augmented view per frame: ``(B, 3, size, size)`` and its :class:`ViewMeta`."""
        check_images(frames, "TwoViewAugment input", channels=3)
        g = generator if generator is not None else torch.default_generator
        views, metas = [], []
        for img in frames.float():
            v, m = self._one_view(img, g)
            views.append(v)
            metas.append(m)
        table = torch.tensor(metas, dtype=torch.float32, device=frames.device)
        meta = ViewMeta(**{k: table[:, i] for i, k in enumerate(_META_FIELDS)})
        return (torch.stack(views) - self.mean) / self.std, meta

    def forward(
        self, frames: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, ViewMeta, ViewMeta]:
        x1, m1 = self.view(frames, generator)
        x2, m2 = self.view(frames, generator)
        return x1, x2, m1, m2


__all__ = [
    "TwoViewAugment",
    "ViewAugmentConfig",
    "ViewMeta",
    "correspondence_grid",
    "region_correspondence",
    "sample_crop_box",
]
