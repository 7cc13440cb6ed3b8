"""Action representations: absolute joint targets or deltas relative to the current state.

``action_mode="absolute"`` serves the recorded targets as they are. ``action_mode="delta"``
serves an action chunk relative to the state at the time of the observation (LeRobot's
"relative to the observation", the paper's delta joint positions)::

    delta[t, i, :n] = action[t + i, :n] - qpos[t, :n]      i = 0 .. k - 1
    delta[t, i, n:] = action[t + i, n:]                    (the gripper command stays absolute)

``n = delta_dims``: the first ``n`` action entries are joint targets in the units of the first
``n`` state entries; ``None`` means every action entry but the last (the study's 7 joints +
gripper command). The whole chunk is taken relative to ``qpos[t]`` rather than each step to
its own ``qpos[t + i]`` because a policy knows only the current state when it acts: with
``qpos[t]`` the chunk converts back to absolute targets exactly (:func:`to_absolute`), and
chunks predicted at different steps can be ensembled as absolute targets. Step ``i = 0`` is
the per-step delta ``action[t] - qpos[t]``.

This module is the one home of the conversion: the dataset applies :func:`to_delta`, the
policy :func:`to_absolute`.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

ACTION_MODES = ("absolute", "delta")

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def check_action_mode(mode: object, name: str = "action_mode") -> str:
    """``mode`` must be one of :data:`ACTION_MODES`; returns it."""
    if mode not in ACTION_MODES:
        raise ValueError(f"{name} must be one of {ACTION_MODES}, got {mode!r}")
    return str(mode)


def resolve_delta_dims(delta_dims: int | None, action_dim: int, state_dim: int) -> int:
    """The number of leading action entries taken relative to the state.

    Args:
        delta_dims: Requested count, or ``None`` for ``action_dim - 1`` (all but the gripper).
        action_dim: ``A``. state_dim: ``S``.

    Raises:
        ValueError: the count is not in ``[1, min(A, S)]``.
    """
    n = action_dim - 1 if delta_dims is None else delta_dims
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= min(action_dim, state_dim):
        raise ValueError(
            f"delta_dims must be an int in [1, min(action_dim, state_dim)] = "
            f"[1, {min(action_dim, state_dim)}] (action_dim={action_dim}, state_dim={state_dim}), "
            f"got {delta_dims!r}" + (" (None means action_dim - 1)" if delta_dims is None else "")
        )
    return n


def delta_entries(
    action_mode: object, delta_dims: int | None, action_dim: int, state_dim: int
) -> int:
    """The leading action entries taken relative to the state for ``action_mode``: 0 in
    ``"absolute"`` mode, :func:`resolve_delta_dims` in ``"delta"`` mode.

    Raises:
        ValueError: an unknown mode, or a count out of range (as :func:`resolve_delta_dims`).
    """
    mode = check_action_mode(action_mode)
    return resolve_delta_dims(delta_dims, action_dim, state_dim) if mode == "delta" else 0


def to_delta(action: ArrayT, state: ArrayT, delta_dims: int) -> ArrayT:
    """Absolute chunk ``(..., k, A)`` -> relative to ``state`` ``(..., S)`` on the first
    ``delta_dims`` entries (the others are unchanged); returns a new array."""
    out = action.clone() if isinstance(action, torch.Tensor) else action.copy()
    out[..., :delta_dims] -= state[..., None, :delta_dims]
    return out


def to_absolute(action: ArrayT, state: ArrayT, delta_dims: int) -> ArrayT:
    """Inverse of :func:`to_delta`: relative chunk ``(..., k, A)`` + ``state`` ``(..., S)``."""
    out = action.clone() if isinstance(action, torch.Tensor) else action.copy()
    out[..., :delta_dims] += state[..., None, :delta_dims]
    return out


def chunk_moments(
    action: np.ndarray, qpos: np.ndarray, chunk_size: int, delta_dims: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Sums over every valid entry of every delta chunk of one episode, in O(T).

    For ``j`` in ``t .. min(t + k, T) - 1`` the entry is ``action[j] - qpos[t]`` (joint part);
    each ``j`` pairs with the ``c_j`` states ``t`` in ``[max(j - k + 1, 0), j]``, so
    ``sum (a_j - q_t) = c_j a_j - Q_j`` and ``sum (a_j - q_t)^2 = c_j a_j^2 - 2 a_j Q_j + Q2_j``
    with window sums ``Q_j``, ``Q2_j`` of ``q`` and ``q^2`` from cumulative sums (float64).

    Returns:
        ``(sum (A,), sum of squares (A,), count)``.
    """
    a = action.astype(np.float64)
    n = delta_dims
    length = a.shape[0]
    j = np.arange(length)
    lo = np.maximum(j - chunk_size + 1, 0)
    count = (j - lo + 1).astype(np.float64)[:, None]
    q = qpos[:, :n].astype(np.float64)
    zeros = np.zeros((1, n))
    c1 = np.concatenate([zeros, np.cumsum(q, axis=0)])
    c2 = np.concatenate([zeros, np.cumsum(q * q, axis=0)])
    q_sum, q2_sum = c1[j + 1] - c1[lo], c2[j + 1] - c2[lo]
    total = (count * a).sum(0)
    squares = (count * a * a).sum(0)
    total[:n] -= q_sum.sum(0)
    squares[:n] += (-2.0 * a[:, :n] * q_sum + q2_sum).sum(0)
    return total, squares, int(count.sum())
