"""The runtime's speed settings: validated, reaching every task, and bf16 training that follows
fp32's loss curve."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import tactile_zoo as tz
from tactile_zoo.layers.batchnorm import (
    LiveFoldedConv2d,
    conv_bn_pairs,
    fold_key,
    live_fold_probe,
)
from tactile_zoo.training import RunConfig, runtime, speed
from tactile_zoo.training.act import act_param_groups
from tactile_zoo.training.speed import resolve_amp

from ..act.tiny import tiny_batch, tiny_policy
from .test_runtime import TASKS, _task_config, episode_dirs  # noqa: F401  (fixture)


@pytest.mark.parametrize("name", ["channels_last", "fold_frozen_bn", "compile"])
def test_switches_must_be_booleans(name: str) -> None:
    with pytest.raises(ValueError, match=f"RunConfig.{name} must be true or false"):
        RunConfig(output_dir="o", **{name: "yes"})


def test_defaults_are_the_fast_safe_ones() -> None:
    run = RunConfig(output_dir="o")
    assert (run.amp, run.channels_last, run.fold_frozen_bn, run.compile) == (
        "auto",
        True,
        True,
        False,
    )
    assert {"channels_last", "fold_frozen_bn", "compile"} <= set(RunConfig.RESUMABLE)


def test_bf16_is_refused_where_the_cpu_lacks_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(speed, "cpu_has_native_bf16", lambda: False)
    with pytest.raises(ValueError, match="no native bf16"):
        resolve_amp("bf16", torch.device("cpu"))
    assert resolve_amp("auto", torch.device("cpu")) == (None, False)  # auto falls back to fp32
    assert resolve_amp("off", torch.device("cpu")) == (None, False)


def test_build_adamw_is_fused_on_the_cpu_and_refuses_an_implementation_choice() -> None:
    params = [torch.nn.Parameter(torch.randn(3, 3))]
    assert speed.build_adamw(params, lr=1e-3).defaults["fused"] is True
    with pytest.raises(ValueError, match="chooses the implementation"):
        speed.build_adamw(params, foreach=True)


def test_build_adamw_falls_back_to_foreach(monkeypatch: pytest.MonkeyPatch) -> None:
    real = torch.optim.AdamW

    def no_fused(params: Any, **kwargs: Any) -> torch.optim.AdamW:
        if kwargs.get("fused"):
            raise RuntimeError("fused=True requires all the params to be on a supported device")
        return real(params, **kwargs)

    monkeypatch.setattr(torch.optim, "AdamW", no_fused)
    opt = speed.build_adamw([torch.nn.Parameter(torch.randn(2))])
    assert opt.defaults["foreach"] is True and not opt.defaults["fused"]


def test_compile_needs_a_cpp_compiler_on_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(speed.shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="C\\+\\+ compiler"):
        speed.compile_model(torch.nn.Linear(2, 2), torch.device("cpu"))


@pytest.mark.parametrize("task", TASKS)
def test_every_switch_reaches_every_task(
    task: str,
    episode_dirs: dict[str, Path],  # noqa: F811
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from tactile_zoo.cli import train_from_config

    seen: dict[str, Any] = {"forward": []}
    real_adamw, real_cl = speed.build_adamw, speed.to_channels_last

    def adamw(*args: Any, **kwargs: Any) -> torch.optim.AdamW:
        seen["optimizer"] = real_adamw(*args, **kwargs)
        return seen["optimizer"]

    def channels_last(module: torch.nn.Module) -> torch.nn.Module:
        seen["channels_last"] = module
        return real_cl(module)

    def compile_model(module: torch.nn.Module, device: torch.device) -> Any:
        seen["compiled"] = module

        def call(*args: Any) -> Any:
            # What the step sees: autocast on, 4-D weights channels-last, no frozen
            # BatchNorm left unfolded after a convolution (but where this machine's probe
            # found the fold wrong for that layer shape).
            four_d = [p for p in module.parameters() if p.dim() == 4]
            unfolded = [
                pair
                for pair in conv_bn_pairs(module)
                if type(getattr(pair[0], pair[2])).__name__ == "FrozenBatchNorm2d"
                and live_fold_probe(fold_key(getattr(pair[0], pair[1]))).ok
            ]
            seen["forward"].append(
                (
                    torch.is_autocast_enabled("cpu"),
                    all(p.is_contiguous(memory_format=torch.channels_last) for p in four_d),
                    not unfolded,
                )
            )
            seen["live_folded"] = max(
                seen.get("live_folded", 0),
                sum(type(m) is LiveFoldedConv2d for m in module.modules()),
            )
            seen["guarded"] = sum(isinstance(m, speed._NarrowGuard) for m in module.modules())
            return module(*args)

        return call

    monkeypatch.setattr(runtime, "build_adamw", adamw)
    monkeypatch.setattr(runtime, "to_channels_last", channels_last)
    monkeypatch.setattr(runtime, "compile_model", compile_model)
    monkeypatch.setattr(speed, "cpu_has_native_bf16", lambda: True)  # any CPU runs bf16
    overrides = {"steps": 1, "checkpoint_every": 0, "amp": "bf16", "compile": True}
    train_from_config(_task_config(task, tmp_path / "run", episode_dirs, **overrides))
    assert seen["channels_last"] is seen["compiled"], "the task itself, before compiling"
    assert seen["optimizer"].defaults["fused"] is True
    assert seen["forward"] and all(all(checks) for checks in seen["forward"]), seen["forward"]
    if task == "act":  # its tiny ResNet cameras have frozen BatchNorms; folded only while training
        assert seen["live_folded"] > 0
    assert not any(type(m) is LiveFoldedConv2d for m in seen["compiled"].modules())
    # The one-column guard is on exactly where this machine's bf16 needs it, and only then.
    assert (seen["guarded"] > 0) == (not speed.cpu_bf16_narrow_conv_ok())
    assert not any(isinstance(m, speed._NarrowGuard) for m in seen["compiled"].modules())


#: bf16 training's loss may differ from fp32's by this much (relative) at every one of the 50
#: steps on a fixed batch: bf16 rounds activations to 8 mantissa bits (~0.4% each) and the
#: steps' differences compound; measured at 0.74% at worst (torch 2.14.1, x86 CPU).
BF16_LOSS_TOLERANCE = 0.03


def _loss_curve(amp: torch.dtype | None, steps: int = 50) -> list[float]:
    torch.manual_seed(0)
    policy = tiny_policy().train()
    batch = tiny_batch(policy, 4, generator=torch.Generator().manual_seed(1))
    speed.to_channels_last(policy)
    optimizer = speed.build_adamw(act_param_groups(policy, lr=1e-3, backbone_lr=1e-4))
    losses = []
    torch.manual_seed(2)  # the same dropout masks and CVAE noise in both precisions
    for _ in range(steps):
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=amp or torch.float32, enabled=amp is not None):
            loss, _ = policy(batch)
        loss.float().backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    return losses


def test_bf16_loss_curve_follows_fp32_over_50_steps() -> None:
    # Numerics only: a CPU without native bf16 emulates it (slowly, hence refused by the
    # runtime) with the same rounding, so this runs everywhere.
    fp32, bf16 = _loss_curve(None), _loss_curve(torch.bfloat16)
    assert fp32[-1] < 0.7 * fp32[0], "the fixed batch is being fitted"
    worst = max(abs(b - f) / f for f, b in zip(fp32, bf16, strict=True))
    assert worst <= BF16_LOSS_TOLERANCE, f"bf16 deviates from fp32 by {worst:.3f} (relative)"


def test_the_training_fold_keeps_the_batchnorm_where_the_machine_probe_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What fit() enters (speed.folded_frozen_batchnorm) asks the per-process probe; a layer
    shape it finds wrong stays unfolded for the run, the others fold."""
    from tactile_zoo.layers import batchnorm

    def stem_is_wrong(key: batchnorm.FoldKey) -> batchnorm.FoldProbe:
        error = 1.0 if key.kernel_size == (7, 7) else 0.0
        return batchnorm.FoldProbe(key, {"grad_weight": error}, {"grad_weight": 0.0}, 1e-4)

    monkeypatch.setattr(batchnorm, "live_fold_probe", stem_is_wrong)
    encoder = tz.create_encoder("resnet18", img_size=(32, 32))
    with speed.folded_frozen_batchnorm(encoder) as count:
        assert count == 19
        assert type(encoder.backbone.conv1) is torch.nn.Conv2d
        assert type(encoder.backbone.layer1[0].conv1) is LiveFoldedConv2d
    assert not any(type(m) is LiveFoldedConv2d for m in encoder.modules())


def _weight_grad(conv: torch.nn.Conv2d, x: torch.Tensor, g_out: torch.Tensor, bf16: bool) -> Any:
    conv.weight.grad = None
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        y = conv(x)
    y.float().backward(g_out)
    return y.dtype, conv.weight.grad


@settings(max_examples=12, deadline=None)
@given(
    height=st.integers(1, 7),
    kernel=st.sampled_from([(3, 1), (7, 3)]),
    channels_last=st.booleans(),
)
def test_the_narrow_guard_gives_one_column_inputs_fp32_weight_gradients(
    height: int, kernel: tuple[int, int], channels_last: bool
) -> None:
    # Where cpu_bf16_narrow_conv_ok fails, oneDNN's bf16 gradient here is garbage (NaN
    # included) in about half the calls: several calls each, against fp32.
    gen = torch.Generator().manual_seed(height)
    conv = torch.nn.Conv2d(8, 16, kernel[0], stride=2, padding=kernel[1], bias=False)
    x = torch.randn(2, 8, height, 1, generator=gen)
    if channels_last:
        conv, x = (
            conv.to(memory_format=torch.channels_last),
            x.to(memory_format=torch.channels_last),
        )
    g_out = torch.randn(conv(x).shape, generator=gen)
    _, ref = _weight_grad(conv, x, g_out, bf16=False)
    with speed.guarded_narrow_convs(conv) as count:
        assert count == 1
        for _ in range(4):
            dtype, got = _weight_grad(conv, x, g_out, bf16=True)
            assert dtype == torch.bfloat16, "the output keeps the autocast dtype"
            # g_out reaches the fp32 convolution through the output's bf16 cast.
            torch.testing.assert_close(got, ref, rtol=2e-2, atol=2e-2 * float(ref.abs().max()))
    assert type(conv) is torch.nn.Conv2d


def test_the_narrow_guard_swaps_strided_convs_only_and_changes_no_tensor() -> None:
    encoder = tz.create_encoder("resnet18", img_size=(32, 32))
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    strided = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d) and m.stride[-1] > 1]
    with speed.guarded_narrow_convs(encoder, enabled=False) as count:
        assert count == 0 and not any(isinstance(m, speed._NarrowGuard) for m in encoder.modules())
    x = torch.randn(2, 3, 32, 32)  # wider than a column everywhere: the bf16 path, untouched
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        unguarded = encoder(x)
    with speed.guarded_narrow_convs(encoder) as count:
        assert count == len(strided) == 7  # the stem, and 3 stages x (first conv, downsample)
        guarded = [m for m in encoder.modules() if isinstance(m, speed._NarrowGuard)]
        assert guarded == strided
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            assert torch.equal(encoder(x), unguarded)
    assert not any(isinstance(m, speed._NarrowGuard) for m in encoder.modules())
    after = encoder.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
