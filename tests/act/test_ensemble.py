"""TemporalEnsembler: LeRobot's online rule (golden), the offline weighted mean, buffer reuse."""

from __future__ import annotations

import json

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from safetensors.torch import load_file

from tactile_zoo.act import TemporalEnsembler

from ..conftest import GOLDENS_DIR

pytestmark = pytest.mark.usefixtures("torch_single_thread")

GOLDEN = GOLDENS_DIR / "temporal_ensembling"


def offline_ensemble(chunks: torch.Tensor, coeff: float) -> torch.Tensor:
    """Original ACT's offline rule: for each step t, weight the predictions for t made at steps
    u = max(0, t - k + 1) .. t by exp(-coeff * i), i = 0 for the oldest. ``chunks`` (T, B, k, A)."""
    steps, _, k, _ = chunks.shape
    out = []
    for t in range(steps):
        preds = torch.stack([chunks[u, :, t - u] for u in range(max(0, t - k + 1), t + 1)])
        w = torch.exp(-coeff * torch.arange(len(preds), dtype=torch.float64))
        out.append((preds.double() * w[:, None, None]).sum(0) / w.sum())
    return torch.stack(out)


def test_golden_lerobot_online_rule() -> None:
    tensors = load_file(str(GOLDEN / "io.safetensors"))
    cases = json.loads((GOLDEN / "config.json").read_text())["cases"]
    assert len(cases) == 2
    for case in cases:
        i = case["case"]
        chunks, expected = tensors[f"case{i}.chunks"], tensors[f"case{i}.actions"]
        assert chunks.shape == (
            case["steps"],
            case["batch"],
            case["chunk_size"],
            case["action_dim"],
        )
        ens = TemporalEnsembler(case["coeff"], case["chunk_size"])
        got = torch.stack([ens.update(chunks[t]) for t in range(case["steps"])])
        assert (got - expected).abs().max().item() <= 1e-5
        # A reset starts over: the second episode reproduces the golden as well.
        ens.reset()
        again = torch.stack([ens.update(chunks[t]) for t in range(case["steps"])])
        assert torch.equal(again, got)


@given(
    coeff=st.sampled_from([0.0, 0.01, 0.1, -0.05]),
    chunk=st.integers(1, 7),
    batch=st.integers(1, 3),
    steps=st.integers(1, 20),
)
def test_online_equals_offline_weighted_mean(
    coeff: float, chunk: int, batch: int, steps: int
) -> None:
    chunks = torch.randn(steps, batch, chunk, 2)
    ens = TemporalEnsembler(coeff, chunk)
    online = torch.stack([ens.update(chunks[t]) for t in range(steps)])
    torch.testing.assert_close(online.double(), offline_ensemble(chunks, coeff), atol=1e-5, rtol=0)


def test_positive_coeff_weighs_the_oldest_prediction_most() -> None:
    ens = TemporalEnsembler(1.0, 4)
    ens.update(torch.zeros(1, 4, 1))
    action = ens.update(torch.ones(1, 4, 1))
    # Two predictions for step 1: 0 (old, weight 1) and 1 (new, weight e^-1).
    expected = torch.exp(torch.tensor(-1.0)) / (1 + torch.exp(torch.tensor(-1.0)))
    assert torch.allclose(action, expected.view(1, 1))


def test_buffers_are_reused_and_returned_actions_are_kept() -> None:
    ens = TemporalEnsembler(0.01, 5)
    chunks = torch.randn(12, 2, 5, 3)
    first = ens.update(chunks[0])
    assert ens._buffers is not None
    ptrs = [b.data_ptr() for b in ens._buffers]
    kept = [first] + [ens.update(c) for c in chunks[1:]]
    assert [b.data_ptr() for b in ens._buffers] == ptrs
    ens.reset()
    ens.update(chunks[0])
    assert [b.data_ptr() for b in ens._buffers] == ptrs
    # Returned actions are not views into the ring buffers.
    torch.testing.assert_close(torch.stack(kept).double(), offline_ensemble(chunks, 0.01))


def test_works_under_inference_mode_then_outside() -> None:
    ens = TemporalEnsembler(0.1, 3)
    chunks = torch.randn(4, 1, 3, 2)
    with torch.inference_mode():
        a = [ens.update(chunks[0]), ens.update(chunks[1])]
    a += [ens.update(chunks[2]), ens.update(chunks[3])]
    torch.testing.assert_close(torch.stack(a).double(), offline_ensemble(chunks, 0.1))


def test_bad_inputs() -> None:
    ens = TemporalEnsembler(0.01, 4)
    with pytest.raises(ValueError, match=r"expected a chunk of shape \(B, 4, A\), got \(1, 5, 2\)"):
        ens.update(torch.zeros(1, 5, 2))
    with pytest.raises(TypeError, match="floating-point"):
        ens.update(torch.zeros(1, 4, 2, dtype=torch.long))
    ens.update(torch.zeros(1, 4, 2))
    with pytest.raises(ValueError, match="changed mid-episode"):
        ens.update(torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        TemporalEnsembler(0.01, 0)
    # A coefficient far below 0 over a long chunk: weights beyond float32, refused at once
    # rather than averaging into NaN.
    with pytest.raises(ValueError, match=r"coeff -1.0 over chunk_size 100 .* beyond float32"):
        TemporalEnsembler(-1.0, 100)
    TemporalEnsembler(-0.5, 100)  # exp(49.5): finite
