"""The safety invariants of every command a station receives, in one place.

Whoever commands a station (:class:`~tactile_zoo.rollout.PolicyRunner`, the
:class:`~tactile_zoo.rollout.Recorder` with any action source, the bilateral teleoperation of
:mod:`tactile_zoo.hw.teleop`) passes each target through a :class:`CommandGuard`, which makes
it satisfy, for the measured state ``s`` of this step and the previous command ``c_prev``::

    1. the target is a real-valued (A,) or (1, A) array   else InvalidActionError (refused)
    2. s is finite, and every entry that is an action         else UnsafeCommand (hold):
       (a joint) lies in [low - tol, high + tol]              never used as a reference
    3. the target is finite                                   else UnsafeCommand (hold)
    4. low <= c <= high                                       clamped
    5. |c - s| <= max_step on the entries measured in s       clamped
    6. |c - c_prev| <= max_step (after the first command)     clamped; no c satisfies both 5
                                                              and 6 (s jumped): UnsafeCommand

5 bounds how far the arm is ever sent from where it *is*: a reading of ``inf`` or a stale
reference can no longer send it to a joint limit in one step. 6 bounds how far the command
moves in one step, so a measured state that jumps (a glitching encoder, a wrong frame) cannot
drag the command along: a state that moved more than ``max_step`` beyond the last command's
reach is treated like a NaN reading. ``tol`` (:data:`STATE_TOLERANCE`) absorbs encoder noise
and the float32 rounding of a state observed at a limit.

:func:`joint_step_limits` turns joint velocity limits into the largest per-step change at a
control rate: the bound stations check ``max_step`` against before anything connects.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .station import StationSpec

__all__ = [
    "STATE_TOLERANCE",
    "CommandGuard",
    "InvalidActionError",
    "UnsafeCommand",
    "check_max_step",
    "joint_step_limits",
]

#: How far (rad) a measured joint may lie outside its limits and still count as in range:
#: encoder noise and the float32 rounding of a state read at a limit, nothing a real arm does.
STATE_TOLERANCE = 1e-3


class InvalidActionError(ValueError):
    """An action of the wrong shape or of a non-real dtype (complex, str, bool, object)."""


class UnsafeCommand(Exception):
    """No safe command exists this step: the station must hold.

    Attributes:
        what: ``"non-finite action"``, ``"unsafe measured state"`` or ``"measured state
            jumped"``.
        detail: Which entries and values.
    """

    def __init__(self, what: str, detail: str) -> None:
        super().__init__(f"{what}: {detail}")
        self.what = what
        self.detail = detail

    def at_step(self, step: int) -> str:
        """``"<what> at step <step>: <detail>"``, the reason a runner reports."""
        return f"{self.what} at step {step}: {self.detail}"


def joint_step_limits(velocity_limits: Sequence[float], control_hz: float) -> tuple[float, ...]:
    """The largest joint change per control step (rad) that stays within ``velocity_limits``
    (rad/s) at ``control_hz``: ``v / control_hz`` per joint."""
    return tuple(float(v) / float(control_hz) for v in velocity_limits)


def check_max_step(
    max_step: float, velocity_limits: Sequence[float], control_hz: float, field: str
) -> None:
    """Raise ``ValueError`` naming ``field`` when ``max_step`` (rad per step) exceeds, on any
    joint, the step its velocity limit allows at ``control_hz``."""
    limits = joint_step_limits(velocity_limits, control_hz)
    worst = min(limits)
    if max_step > worst:
        joint = limits.index(worst) + 1
        raise ValueError(
            f"{field}: {max_step} rad per step at {control_hz:g} Hz is "
            f"{max_step * control_hz:.3g} rad/s, beyond joint {joint}'s velocity limit of "
            f"{velocity_limits[joint - 1]} rad/s; at most {worst:.4f} rad per step "
            f"(velocity limit / control_hz)"
        )


def _real_array(x: Any, where: str) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor: keep its dtype for the check below
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as err:  # ragged sequences and the like
        raise InvalidActionError(f"{where}: expected a real-valued array, got {x!r}") from err
    if a.dtype == np.bool_ or a.dtype.kind not in "iuf":
        raise InvalidActionError(
            f"{where}: expected real numbers (a float or integer array), got dtype {a.dtype}"
        )
    return a


@dataclass(frozen=True, eq=False)
class CommandGuard:
    """The invariants of the module docstring for one station's action layout.

    Attributes:
        names: Action entry names (for messages).
        low: ``(A,)`` lowest command.
        high: ``(A,)`` highest command.
        max_step: ``(A,)`` largest change per step, from the measured state and from the
            previous command.
        state_index: Action entry -> the state entry that measures it (a joint measured by
            its position); entries without one (a gripper command) are bound by 4 and 6 only.
        state_dim: Length of the measured state.
        tolerance: How far a measured entry may lie outside ``[low, high]`` (rad).
    """

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    max_step: np.ndarray
    state_index: Mapping[int, int]
    state_dim: int
    tolerance: float = STATE_TOLERANCE

    def __post_init__(self) -> None:
        n = len(self.names)
        for name in ("low", "high", "max_step"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (n,) or not np.isfinite(value).all():
                raise ValueError(f"CommandGuard.{name}: expected {n} finite values, got {value}")
            object.__setattr__(self, name, value)
        if not (self.low < self.high).all() or not (self.max_step > 0).all():
            raise ValueError("CommandGuard: expected low < high and max_step > 0")

    @classmethod
    def from_spec(cls, spec: StationSpec) -> CommandGuard:
        """The guard of a station: its limits and ``max_step``; joints are measured by the
        state entries of the same name."""
        return cls(
            names=tuple(spec.action_names),
            low=np.asarray(spec.action_low, dtype=np.float64),
            high=np.asarray(spec.action_high, dtype=np.float64),
            max_step=np.asarray(spec.max_step, dtype=np.float64),
            state_index={
                j: spec.state_names.index(name)
                for j, name in enumerate(spec.action_names)
                if name in spec.state_names
            },
            state_dim=spec.state_dim,
        )

    @property
    def action_dim(self) -> int:
        return len(self.names)

    def action(self, x: Any, where: str = "action") -> np.ndarray:
        """``x`` as a float64 ``(A,)`` array: a real ``(A,)`` or ``(1, A)`` array (or tensor).

        Raises:
            InvalidActionError: any other shape (``(2, 4)`` is not flattened) or a complex,
                string, bool or object dtype (nothing is coerced). Non-finite values pass:
                :meth:`command` turns them into a hold.
        """
        a = _real_array(x, where)
        n = self.action_dim
        if a.shape not in ((n,), (1, n)):
            raise InvalidActionError(
                f"{where}: expected one ({n},) or (1, {n}) action, got shape {a.shape}"
            )
        return a.reshape(n).astype(np.float64)

    def state_problem(self, state: Any) -> str | None:
        """Why ``state`` cannot be a reference (non-finite, out of range, wrong shape), or
        ``None`` when it can."""
        try:
            s = np.asarray(state, dtype=np.float64)
        except (TypeError, ValueError):
            return f"expected {self.state_dim} real numbers, got {state!r}"
        if s.shape != (self.state_dim,):
            return f"expected shape ({self.state_dim},), got {s.shape}"
        bad = [i for i in range(len(s)) if not np.isfinite(s[i])]
        if bad:
            return "non-finite entries " + ", ".join(f"[{i}] = {s[i]}" for i in bad)
        out = []
        for j, i in self.state_index.items():
            if not self.low[j] - self.tolerance <= s[i] <= self.high[j] + self.tolerance:
                out.append(f"{self.names[j]} = {s[i]:.6g} (limits {self.low[j]} .. {self.high[j]})")
        return "outside the limits: " + ", ".join(out) if out else None

    def require_state(self, state: Any, where: str = "") -> None:
        """Raise :class:`UnsafeCommand` (``"unsafe measured state"``) when ``state`` cannot be a
        reference (:meth:`state_problem`); ``where`` prefixes the detail (an arm's name)."""
        problem = self.state_problem(state)
        if problem is not None:
            raise UnsafeCommand(
                "unsafe measured state", f"{where}: {problem}" if where else problem
            )

    def command(self, target: Any, state: Any, previous: np.ndarray | None = None) -> np.ndarray:
        """The safe command for ``target`` given this step's measured ``state`` and the
        ``previous`` command (``None`` at the first step): ``target`` clamped by 4-6.

        Raises:
            InvalidActionError: a malformed ``target`` (see :meth:`action`).
            UnsafeCommand: the station must hold (non-finite target, unusable state, a jump).
        """
        t = self.action(target)
        self.require_state(state)
        if not np.isfinite(t).all():
            raise UnsafeCommand("non-finite action", str(t.tolist()))
        s = np.asarray(state, dtype=np.float64)
        lo, hi = self.low.copy(), self.high.copy()
        for j, i in self.state_index.items():
            lo[j] = max(lo[j], s[i] - self.max_step[j])
            hi[j] = min(hi[j], s[i] + self.max_step[j])
        # A state read just beyond a limit (within the tolerance) leaves [limit, limit].
        lo, hi = np.minimum(lo, self.high), np.maximum(hi, self.low)
        if previous is not None:
            p = np.asarray(previous, dtype=np.float64)
            lo, hi = np.maximum(lo, p - self.max_step), np.minimum(hi, p + self.max_step)
            # Only measured entries can jump: an unmeasured one keeps [low, high] above, and
            # the previous command lies inside it.
            jumped = [int(j) for j in np.flatnonzero(lo > hi)]
            if jumped:
                raise UnsafeCommand(
                    "measured state jumped",
                    ", ".join(
                        f"{self.names[j]}: measured {s[self.state_index[j]]:.6g}, last command "
                        f"{p[j]:.6g}, max_step {self.max_step[j]:g}"
                        for j in jumped
                    ),
                )
        return np.clip(t, lo, hi)
