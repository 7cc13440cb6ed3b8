"""SARL loss terms against the upstream goldens, and the view geometry they rely on."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file

from tactile_zoo.training.sarl_losses import (
    PrototypeDistributionLoss,
    RegionAffinityLoss,
    SaliencyAlignmentLoss,
    byol_loss,
)
from tactile_zoo.training.views import ViewMeta, correspondence_grid, region_correspondence

from ..conftest import GOLDENS_DIR

GOLDEN = GOLDENS_DIR / "sarl" / "io.safetensors"


@pytest.fixture(scope="module")
def golden() -> dict[str, torch.Tensor]:
    return load_file(str(GOLDEN))


def _meta(g: dict[str, torch.Tensor], which: str) -> ViewMeta:
    prefix = f"{which}."
    return ViewMeta.from_dict({k[len(prefix) :]: v for k, v in g.items() if k.startswith(prefix)})


def _close(ours: torch.Tensor, ref: torch.Tensor) -> None:
    ours = ours.detach()
    err = abs(float(ours) - float(ref))
    assert err <= 1e-4 * max(1.0, abs(float(ref))), (float(ours), float(ref))


def test_sal_golden(golden: dict[str, torch.Tensor]) -> None:
    layers = ("layer2", "layer3", "layer4")
    loss = SaliencyAlignmentLoss()(
        [golden[f"online_{n}"] for n in layers],
        [golden[f"target_{n}"] for n in layers],
        _meta(golden, "meta1"),
        _meta(golden, "meta2"),
    )
    _close(loss, golden["sal_12"])
    # Relative check too: the golden value itself is small.
    assert float(loss) == pytest.approx(float(golden["sal_12"]), rel=1e-4)


def test_ppda_golden(golden: dict[str, torch.Tensor]) -> None:
    ppda = PrototypeDistributionLoss(dim=256, num_prototypes=32, grid=7, tau=0.1)
    with torch.no_grad():
        ppda.prototypes.copy_(golden["ppda_prototypes"])
    loss = ppda(golden["online_layer3"], golden["target_layer3"])
    _close(loss, golden["ppda_12"])
    assert float(loss.detach()) == pytest.approx(float(golden["ppda_12"]), rel=1e-4)


def test_ram_golden(golden: dict[str, torch.Tensor]) -> None:
    loss = RegionAffinityLoss(6)(
        golden["online_layer3"],
        golden["target_layer3"],
        _meta(golden, "meta1"),
        _meta(golden, "meta2"),
    )
    _close(loss, golden["ram_12"])
    assert float(loss) == pytest.approx(float(golden["ram_12"]), rel=1e-4)


def test_byol_golden(golden: dict[str, torch.Tensor]) -> None:
    loss = byol_loss(golden["byol_p_online"], golden["byol_z_target"])
    _close(loss, golden["byol"])
    assert float(loss) == pytest.approx(float(golden["byol"]), rel=1e-4)


def _full_view(b: int, flip: float = 0.0, size: float = 224.0) -> ViewMeta:
    ones = torch.ones(b)
    return ViewMeta(
        orig_h=ones * size, orig_w=ones * size, crop_top=ones * 0, crop_left=ones * 0,
        crop_h=ones * size, crop_w=ones * size, flip=ones * flip, view_size=ones * size,
    )  # fmt: skip


def test_identity_views_map_cells_onto_themselves() -> None:
    m = _full_view(2)
    grid, mask = correspondence_grid(m, m, 7, 7)
    feat = torch.randn(2, 4, 7, 7)
    warped = torch.nn.functional.grid_sample(feat, grid, align_corners=False)
    inside = mask[:, 0].bool()
    assert torch.allclose(
        warped.permute(0, 2, 3, 1)[inside], feat.permute(0, 2, 3, 1)[inside], atol=1e-5
    )
    idx, valid = region_correspondence(m, m, 6)
    assert valid.all() and torch.equal(idx, torch.arange(36).expand(2, 36))


def test_flip_mirrors_region_indices() -> None:
    idx, valid = region_correspondence(_full_view(1), _full_view(1, flip=1.0), 6)
    assert valid.all()
    rows, cols = idx[0] // 6, idx[0] % 6
    assert torch.equal(rows, torch.arange(36) // 6)
    assert torch.equal(cols, 5 - torch.arange(36) % 6)


def test_identity_views_give_zero_spatial_losses() -> None:
    torch.manual_seed(0)
    f = [torch.randn(3, 8, 14, 14).abs()]
    m = _full_view(3)
    assert float(SaliencyAlignmentLoss()(f, f, m, m)) < 1e-10
    assert float(RegionAffinityLoss(6)(f[0], f[0], m, m)) < 1e-10
    assert float(PrototypeDistributionLoss(8, 4)(f[0], f[0]).detach()) < 1e-10


def test_target_side_is_stop_gradient() -> None:
    s = torch.randn(2, 8, 14, 14, requires_grad=True)
    t = torch.randn(2, 8, 14, 14, requires_grad=True)
    m1, m2 = _full_view(2), _full_view(2, flip=1.0)
    loss = SaliencyAlignmentLoss()([s], [t], m1, m2) + RegionAffinityLoss()(s, t, m1, m2)
    loss = loss + PrototypeDistributionLoss(8, 4)(s, t)
    loss.backward()
    assert s.grad is not None and s.grad.abs().sum() > 0
    assert t.grad is None


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"\(B, D\)"):
        byol_loss(torch.randn(2, 3), torch.randn(2, 4))
    with pytest.raises(ValueError, match="channels"):
        PrototypeDistributionLoss(8, 4)(torch.randn(2, 5, 7, 7), torch.randn(2, 5, 7, 7))
    with pytest.raises(ValueError, match="missing keys"):
        ViewMeta.from_dict({"flip": torch.zeros(2)})
    with pytest.raises(ValueError, match="equally many"):
        SaliencyAlignmentLoss()([torch.randn(1, 2, 3, 3)], [], _full_view(1), _full_view(1))
