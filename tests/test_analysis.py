"""Participation ratio and linear probe on samples with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from tactile_zoo.analysis import linear_probe, participation_ratio


@given(d=st.integers(2, 32))
def test_pr_isotropic_gaussian_is_close_to_d(d: int) -> None:
    x = torch.randn(20000, d, generator=torch.Generator().manual_seed(d))
    # Sampling noise spreads the eigenvalues by about sqrt(d / N), lowering PR by a few %.
    assert participation_ratio(x) == pytest.approx(d, rel=0.03)


@given(d=st.integers(1, 32), n=st.integers(3, 200))
def test_pr_rank_one_is_one(d: int, n: int) -> None:
    g = torch.Generator().manual_seed(n * 31 + d)
    x = torch.randn(n, 1, generator=g) @ torch.randn(1, d, generator=g) + torch.randn(
        d, generator=g
    )
    assert participation_ratio(x) == pytest.approx(1.0, abs=1e-6)


def test_pr_known_spectrum_and_numpy() -> None:
    # Variances 4, 1, 1 on orthogonal axes -> PR = 36 / 18 = 2 (for the exact covariance).
    rng = np.random.default_rng(0)
    z = rng.standard_normal((50000, 3)) * np.array([2.0, 1.0, 1.0])
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    assert participation_ratio(z @ q) == pytest.approx(2.0, rel=0.02)


def test_pr_bounds_and_errors() -> None:
    x = torch.randn(10, 50)
    pr = participation_ratio(x)
    assert 1.0 <= pr <= 9.0 + 1e-9  # rank <= N - 1
    with pytest.raises(ValueError, match=r"\(N, D\)"):
        participation_ratio(torch.randn(4, 3, 2))
    with pytest.raises(ValueError, match="at least 2"):
        participation_ratio(torch.randn(1, 3))
    with pytest.raises(ValueError, match="zero variance"):
        participation_ratio(torch.ones(5, 3))
    with pytest.raises(ValueError, match="finite"):
        participation_ratio(torch.tensor([[0.0, float("nan")], [1.0, 2.0]]))
    with pytest.raises(TypeError, match="torch.Tensor or numpy"):
        participation_ratio([[1.0, 2.0]])  # type: ignore[arg-type]


@given(d=st.integers(1, 16), k=st.integers(1, 3), seed=st.integers(0, 1000))
def test_probe_linear_target_r2_near_one(d: int, k: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(800, d, generator=g) * 3 + 1
    y = x @ torch.randn(d, k, generator=g) + 0.5 + 0.01 * torch.randn(800, k, generator=g)
    assert linear_probe(x, y) > 0.99


@given(d=st.integers(1, 16), seed=st.integers(0, 1000))
def test_probe_noise_target_r2_near_zero(d: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(4000, d, generator=g)
    y = torch.randn(4000, generator=g)
    assert abs(linear_probe(x, y)) < 0.03


def test_probe_partial_signal() -> None:
    # y = x0 + noise with equal variances -> R^2 = 0.5.
    rng = np.random.default_rng(1)
    x = rng.standard_normal((20000, 4))
    y = x[:, 0] + rng.standard_normal(20000)
    assert linear_probe(x, y) == pytest.approx(0.5, abs=0.03)


def test_probe_is_deterministic_and_validates() -> None:
    x, y = torch.randn(100, 5), torch.randn(100)
    assert linear_probe(x, y, seed=3) == linear_probe(x, y, seed=3)
    with pytest.raises(ValueError, match=r"targets: expected shape \(100,\)"):
        linear_probe(x, torch.randn(99))
    with pytest.raises(ValueError, match="ridge"):
        linear_probe(x, y, ridge=-1.0)
    with pytest.raises(ValueError, match="test_fraction"):
        linear_probe(x, y, test_fraction=1.0)
    with pytest.raises(ValueError, match="too few"):
        linear_probe(x[:4], y[:4])
    with pytest.raises(ValueError, match="constant"):
        linear_probe(x, torch.ones(100))
