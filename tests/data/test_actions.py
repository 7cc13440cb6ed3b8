"""The action representations: delta chunks relative to the state and back."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tactile_zoo.data.actions import chunk_moments, resolve_delta_dims, to_absolute, to_delta

FLOATS = st.floats(-100, 100, allow_nan=False, width=32)


@given(
    chunk=arrays(np.float32, (3, 5, 4), elements=FLOATS),
    state=arrays(np.float32, (3, 6), elements=FLOATS),
    dims=st.integers(1, 4),
)
def test_to_absolute_inverts_to_delta(chunk: np.ndarray, state: np.ndarray, dims: int) -> None:
    delta = to_delta(chunk, state, dims)
    np.testing.assert_array_equal(delta[..., dims:], chunk[..., dims:])
    np.testing.assert_allclose(delta[..., :dims], chunk[..., :dims] - state[:, None, :dims])
    np.testing.assert_allclose(to_absolute(delta, state, dims), chunk, rtol=1e-6, atol=1e-4)
    back = to_absolute(torch.from_numpy(delta), torch.from_numpy(state), dims)
    np.testing.assert_allclose(back.numpy(), chunk, rtol=1e-6, atol=1e-4)
    assert not np.shares_memory(delta, chunk)  # a new array: the input is untouched


@given(
    length=st.integers(1, 30),
    chunk_size=st.integers(1, 12),
    dims=st.integers(1, 3),
    seed=st.integers(0, 2**16),
)
def test_chunk_moments_equal_the_sums_over_every_window(
    length: int, chunk_size: int, dims: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    action = rng.normal(size=(length, 4)).astype(np.float32)
    qpos = rng.normal(size=(length, 5)).astype(np.float32)
    a64, q64 = action.astype(np.float64), qpos.astype(np.float64)  # the sums are float64
    entries = [
        to_delta(a64[t : t + chunk_size][None], q64[t][None], dims)[0] for t in range(length)
    ]
    flat = np.concatenate(entries)
    total, squares, count = chunk_moments(action, qpos, chunk_size, dims)
    assert count == len(flat)
    np.testing.assert_allclose(total, flat.sum(0), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(squares, (flat**2).sum(0), rtol=1e-9, atol=1e-9)


def test_resolve_delta_dims() -> None:
    assert resolve_delta_dims(None, 8, 8) == 7  # all but the gripper command
    assert resolve_delta_dims(3, 8, 4) == 3
    for bad in (0, 5, True):
        try:
            resolve_delta_dims(bad, 8, 4)  # type: ignore[arg-type]
        except ValueError as err:
            assert "[1, 4]" in str(err)
        else:
            raise AssertionError(f"delta_dims={bad!r} was accepted")
