"""SARL's loss terms (Khurana et al. 2025), written from the paper's and REFERENCE's description.

- :func:`byol_loss`: ``2 - 2 cos(p_online, sg(z_target))``, batch mean.
- :class:`SaliencyAlignmentLoss` (SAL): channel-summed absolute activation maps, L2-normalised
  over ``H x W``; the target view's map is warped into the source view with ``grid_sample``;
  MSE over the valid overlap; mean over the given layers.
- :class:`PrototypeDistributionLoss` (PPDA): ``7 x 7`` adaptive-average-pooled, L2-normalised
  tokens against ``K`` learnable L2-normalised prototypes, softmax at temperature ``tau``,
  averaged over patches -> an image-level distribution ``Q``; symmetric KL between online and
  target ``Q``.
- :class:`RegionAffinityLoss` (RAM): ``S x S`` average-pooled regions, affinity ``1 - cos``
  per image; source region centres mapped to target regions; MSE between the source affinity on
  the valid regions and the target affinity on their images.

In every term the *target* features are detached (stop-gradient), the source ones are not.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from ..validation import check_images, check_tensor
from .views import ViewMeta, correspondence_grid, region_correspondence

_EPS = 1e-8


def byol_loss(p_online: torch.Tensor, z_target: torch.Tensor) -> torch.Tensor:
    """``mean_b (2 - 2 cos(p_b, sg(z_b)))`` for ``(B, D)`` predictions and target projections."""
    check_tensor(p_online, "p_online")
    check_tensor(z_target, "z_target")
    if p_online.dim() != 2 or p_online.shape != z_target.shape:
        raise ValueError(
            f"byol_loss: expected two (B, D) tensors of one shape, got {tuple(p_online.shape)} "
            f"and {tuple(z_target.shape)}"
        )
    p = F.normalize(p_online, dim=1)
    z = F.normalize(z_target.detach(), dim=1)
    return 2.0 - 2.0 * (p * z).sum(dim=1).mean()


def saliency_map(feat: torch.Tensor) -> torch.Tensor:
    """``(B, C, H, W) -> (B, 1, H, W)``: ``sum_c |F_c|``, L2-normalised over ``H x W`` per image."""
    sal = feat.abs().sum(dim=1, keepdim=True)
    norm = sal.flatten(1).norm(dim=1).clamp_min(_EPS)
    return sal / norm.view(-1, 1, 1, 1)


def grid_tokens(feat: torch.Tensor, grid: int) -> torch.Tensor:
    """``(B, C, H, W) -> (B, grid * grid, C)`` adaptive-average-pooled tokens, row-major."""
    return F.adaptive_avg_pool2d(feat, (grid, grid)).flatten(2).transpose(1, 2)


class SaliencyAlignmentLoss(nn.Module):
    """SAL between online feature maps of one view and target feature maps of the other."""

    def layer_loss(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        source_meta: ViewMeta,
        target_meta: ViewMeta,
    ) -> torch.Tensor:
        """One layer: ``source``/``target`` ``(B, C, H, W)`` -> scalar masked MSE."""
        b, _, h, w = source.shape
        s_sal = saliency_map(source)
        t_sal = saliency_map(target.detach())
        if t_sal.shape[-2:] != (h, w):
            t_sal = F.interpolate(t_sal, size=(h, w), mode="bilinear", align_corners=False)
        grid, mask = correspondence_grid(
            source_meta.to(source.device), target_meta.to(source.device), h, w
        )
        warped = F.grid_sample(
            t_sal, grid.to(t_sal.dtype), mode="bilinear", padding_mode="zeros", align_corners=False
        )
        err = (s_sal - warped).pow(2) * mask
        return err.sum() / mask.sum().clamp_min(1.0)

    def forward(
        self,
        source_feats: Sequence[torch.Tensor],
        target_feats: Sequence[torch.Tensor],
        source_meta: ViewMeta,
        target_meta: ViewMeta,
    ) -> torch.Tensor:
        """Mean over layers of :meth:`layer_loss`; ``*_feats`` are matching lists of ``(B, C, H, W)``."""
        if len(source_feats) != len(target_feats) or not source_feats:
            raise ValueError(
                f"SAL: expected equally many non-empty source and target layers, got "
                f"{len(source_feats)} and {len(target_feats)}"
            )
        for i, (s, t) in enumerate(zip(source_feats, target_feats, strict=True)):
            check_images(s, f"SAL source layer {i}", finite=False)
            check_images(
                t, f"SAL target layer {i}", channels=s.shape[1], batch=s.shape[0], finite=False
            )
        losses = [
            self.layer_loss(s, t, source_meta, target_meta)
            for s, t in zip(source_feats, target_feats, strict=True)
        ]
        return torch.stack(losses).mean()


class PrototypeDistributionLoss(nn.Module):
    """PPDA with ``num_prototypes`` learnable prototypes of size ``dim``.

    The prototypes are shared by the online and target branches and receive gradients from both
    (only the target *features* are detached).
    """

    def __init__(
        self, dim: int = 256, num_prototypes: int = 32, grid: int = 7, tau: float = 0.1
    ) -> None:
        super().__init__()
        if dim <= 0 or num_prototypes <= 0 or grid <= 0 or tau <= 0:
            raise ValueError(
                f"PPDA: dim, num_prototypes, grid and tau must be positive, got {dim}, "
                f"{num_prototypes}, {grid}, {tau}"
            )
        self.grid = grid
        self.tau = tau
        self.prototypes = nn.Parameter(F.normalize(torch.randn(num_prototypes, dim), dim=1))

    def distribution(self, feat: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W) -> (B, K)`` image-level prototype distribution ``Q`` (rows sum to 1)."""
        tokens = F.normalize(grid_tokens(feat, self.grid), dim=-1)
        protos = F.normalize(self.prototypes, dim=1)
        q = torch.softmax(tokens @ protos.t() / self.tau, dim=-1).mean(dim=1)
        return q / q.sum(dim=1, keepdim=True).clamp_min(_EPS)

    @staticmethod
    def symmetric_kl(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
        """``KL(a || b) + KL(b || a)``, each a batch mean, with probabilities floored at 1e-8."""
        a, b = q_a.clamp_min(_EPS), q_b.clamp_min(_EPS)
        log_a, log_b = a.log(), b.log()
        return (a * (log_a - log_b)).sum(1).mean() + (b * (log_b - log_a)).sum(1).mean()

    def forward(self, online: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``online``/``target`` ``(B, dim, H, W)`` layer-3 maps of the two views -> scalar."""
        check_images(
            online, "PPDA online features", channels=self.prototypes.shape[1], finite=False
        )
        check_images(
            target, "PPDA target features", channels=self.prototypes.shape[1], finite=False
        )
        return self.symmetric_kl(self.distribution(online), self.distribution(target.detach()))


class RegionAffinityLoss(nn.Module):
    """RAM over an ``regions x regions`` partition of the feature map."""

    def __init__(self, regions: int = 6) -> None:
        super().__init__()
        if regions < 2:
            raise ValueError(f"RAM: regions must be >= 2, got {regions}")
        self.regions = regions

    @staticmethod
    def affinity(tokens: torch.Tensor) -> torch.Tensor:
        """``(B, P, C) -> (B, P, P)`` pairwise ``1 - cos``."""
        t = F.normalize(tokens, dim=-1)
        return 1.0 - t @ t.transpose(1, 2)

    def forward(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        source_meta: ViewMeta,
        target_meta: ViewMeta,
    ) -> torch.Tensor:
        """``source``/``target`` ``(B, C, H, W)`` -> scalar; images with < 2 valid regions are skipped."""
        check_images(source, "RAM source features", finite=False)
        check_images(
            target,
            "RAM target features",
            channels=source.shape[1],
            batch=source.shape[0],
            finite=False,
        )
        a_s = self.affinity(grid_tokens(source, self.regions))
        a_t = self.affinity(grid_tokens(target.detach(), self.regions))
        mapped, valid = region_correspondence(
            source_meta.to(source.device), target_meta.to(source.device), self.regions
        )
        losses = []
        for b in range(source.shape[0]):
            keep = valid[b].nonzero().flatten()
            if keep.numel() < 2:
                continue
            t_idx = mapped[b, keep]
            losses.append(F.mse_loss(a_s[b][keep][:, keep], a_t[b][t_idx][:, t_idx]))
        if not losses:
            # Keeps the graph connected so DDP sees a gradient (of zero) for every parameter.
            return a_s.sum() * 0.0
        return torch.stack(losses).mean()


__all__ = [
    "PrototypeDistributionLoss",
    "RegionAffinityLoss",
    "SaliencyAlignmentLoss",
    "byol_loss",
    "grid_tokens",
    "saliency_map",
]
