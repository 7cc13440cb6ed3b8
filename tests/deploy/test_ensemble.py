"""ChunkExecution, the chunk-to-action rule the PyTorch and the exported policy share."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_zoo.act import TemporalEnsembler as TorchEnsembler
from tactile_zoo.deploy.ensemble import ChunkExecution, TemporalEnsembler

K, A = 6, 2


def _chunks(n: int) -> np.ndarray:
    return np.random.default_rng(0).standard_normal((n, 1, K, A)).astype(np.float32)


@settings(max_examples=30, deadline=None)
@given(steps=st.integers(1, K), length=st.integers(1, 20))
def test_a_queue_runs_each_chunk_s_first_actions_in_turn(steps: int, length: int) -> None:
    chunks = _chunks(length)
    calls: list[int] = []
    execution = ChunkExecution(None, steps, K, TemporalEnsembler)

    def predict(t: int) -> np.ndarray:
        calls.append(t)
        return chunks[t]

    actions = [execution.step(lambda t=t: predict(t)) for t in range(length)]
    # A forward at steps 0, K', 2K', ...; step t executes action t - u of the chunk from u.
    assert calls == list(range(0, length, steps))
    for t, action in enumerate(actions):
        u = t - t % steps
        np.testing.assert_array_equal(action, chunks[u][:, t - u])
    execution.reset()
    execution.step(lambda: predict(0))
    assert calls[-1] == 0 and len(calls) == len(range(0, length, steps)) + 1


@pytest.mark.parametrize("coeff", [0.0, 0.1])
def test_ensembling_folds_a_chunk_each_step_with_either_array_kind(coeff: float) -> None:
    chunks = _chunks(9)
    numpy_run = ChunkExecution(coeff, 1, K, TemporalEnsembler)
    torch_run = ChunkExecution(coeff, 1, K, TorchEnsembler)
    reference = TemporalEnsembler(coeff, K)
    for chunk in chunks:
        a = numpy_run.step(lambda c=chunk: c)
        b = torch_run.step(lambda c=chunk: torch.from_numpy(c))
        np.testing.assert_allclose(a, reference.update(chunk), rtol=0, atol=0)
        np.testing.assert_allclose(b.numpy(), a, rtol=0, atol=1e-6)
    assert numpy_run.coeff == coeff and torch_run.coeff == coeff


def test_configure_switches_the_rule_and_starts_an_episode() -> None:
    execution = ChunkExecution(0.01, 1, K, TemporalEnsembler)
    execution.step(lambda: _chunks(1)[0])
    assert execution.ensembler is not None and execution.ensembler.steps == 1
    execution.configure(None, 3)
    assert execution.ensembler is None and execution.coeff is None
    assert execution.n_action_steps == 3
    execution.configure(0.1, 1)
    assert execution.ensembler is not None and execution.ensembler.steps == 0
