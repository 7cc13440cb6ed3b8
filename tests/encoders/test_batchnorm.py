"""Frozen BatchNorm folding: the inference rewrite and the live fold used while training."""

from __future__ import annotations

import copy

import pytest
import timm
import torch
from timm.layers import freeze_batch_norm_2d
from torch import nn

from tactile_zoo.encoders.batchnorm import (
    LiveFoldedConv2d,
    conv_bn_pairs,
    fold_frozen_batchnorm,
    live_fold_frozen_batchnorm,
    live_folded_batchnorm,
    unfold_live_batchnorm,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _resnet(seed: int = 0) -> nn.Module:
    """A timm ResNet-18 with frozen BatchNorms whose statistics are far from the identity."""
    torch.manual_seed(seed)
    model = freeze_batch_norm_2d(
        timm.create_model("resnet18", pretrained=False, num_classes=0, global_pool="")
    )
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if type(m).__name__ == "FrozenBatchNorm2d":
                m.running_mean.normal_(0, 0.3, generator=g)
                m.running_var.uniform_(0.5, 2.0, generator=g)
                m.weight.uniform_(0.5, 1.5, generator=g)
                m.bias.normal_(0, 0.2, generator=g)
    return model.train()


def _forward_backward(model: nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, dict]:
    model.zero_grad(set_to_none=True)
    y = model.forward_features(x)
    y.square().mean().backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    return y.detach(), grads


def test_every_resnet_pair_is_found() -> None:
    # 1 stem + 8 blocks x 2 + 3 downsample branches.
    assert len(conv_bn_pairs(_resnet())) == 20


def test_live_fold_keeps_the_state_dict_and_gives_the_same_outputs_and_gradients() -> None:
    plain, folded = _resnet(), _resnet()
    before = folded.state_dict(keep_vars=True)
    assert live_fold_frozen_batchnorm(folded) == 20
    after = folded.state_dict(keep_vars=True)
    assert list(after) == list(before)
    assert all(after[k] is before[k] for k in before), "the very same tensors, nothing copied"
    assert type(folded.conv1) is LiveFoldedConv2d
    assert type(folded.bn1).__name__ == "LiveFoldedFrozenBatchNorm2d"

    x = torch.randn(2, 3, 64, 96, generator=torch.Generator().manual_seed(1))
    y_plain, g_plain = _forward_backward(plain, x)
    y_folded, g_folded = _forward_backward(folded, x)
    torch.testing.assert_close(y_folded, y_plain, rtol=1e-4, atol=1e-4)
    assert g_folded.keys() == g_plain.keys() and len(g_plain) == 20  # the convolution weights
    for name, grad in g_plain.items():
        scale = grad.abs().max()
        torch.testing.assert_close(g_folded[name] / scale, grad / scale, rtol=0, atol=1e-4)


def test_unfold_restores_the_plain_modules() -> None:
    model = _resnet()
    reference = copy.deepcopy(model)
    live_fold_frozen_batchnorm(model)
    assert unfold_live_batchnorm(model) == 20
    assert [type(m) for m in model.modules()] == [type(m) for m in reference.modules()]
    assert not hasattr(model.conv1, "_folded_bn")
    assert live_fold_frozen_batchnorm(model) == 20, "and it can be folded again"


def test_context_manager_undoes_the_fold_even_on_error() -> None:
    model = _resnet()
    with pytest.raises(KeyError), live_folded_batchnorm(model) as count:
        assert count == 20 and type(model.conv1) is LiveFoldedConv2d
        raise KeyError("boom")
    assert type(model.conv1) is nn.Conv2d
    with live_folded_batchnorm(model, enabled=False) as count:
        assert count == 0 and type(model.conv1) is nn.Conv2d


def test_a_copy_of_a_live_folded_model_reads_its_own_batchnorm() -> None:
    model = _resnet()
    live_fold_frozen_batchnorm(model)
    twin = copy.deepcopy(model)
    assert twin.conv1._folded_bn[0] is twin.bn1
    with torch.no_grad():
        twin.bn1.running_mean.add_(1.0)  # only the copy's statistics change
    x = torch.randn(1, 3, 32, 32)
    assert not torch.allclose(twin.forward_features(x), model.forward_features(x))


def test_inference_fold_of_a_live_folded_model_folds_once() -> None:
    model = _resnet().eval()
    x = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        expected = model.forward_features(x)
    live_fold_frozen_batchnorm(model)
    assert fold_frozen_batchnorm(model) == 20
    assert type(model.conv1) is nn.Conv2d and isinstance(model.bn1, nn.Identity)
    with torch.no_grad():
        torch.testing.assert_close(model.forward_features(x), expected, rtol=1e-4, atol=1e-4)


def test_trainable_batchnorm_is_not_live_folded() -> None:
    # nn.BatchNorm2d in train mode normalises with batch statistics: nothing to fold.
    model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), nn.ReLU())
    assert live_fold_frozen_batchnorm(model) == 0
    assert fold_frozen_batchnorm(model.train()) == 0
    assert fold_frozen_batchnorm(model.eval()) == 1  # eval mode: frozen statistics
