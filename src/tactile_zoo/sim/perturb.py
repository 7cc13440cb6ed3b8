"""Noise injected into scripted demonstrations, DART-style (Laskey et al., 2017): the station
executes a perturbed command while the recording keeps the expert's own correction, so a policy
sees states the expert never visits (a grip or a press past the force window) labelled with the
way back.

A perturbed source gives the :class:`~tactile_zoo.rollout.Recorder` both: ``source(obs)`` is the
command executed, ``source.label()`` the action stored (the recorder's ``label`` hook).
:class:`SqueezeBursts` closes :class:`~.experts.SqueezeExpert`'s grip further;
:class:`PressBursts` presses :class:`~.experts.WipeExpert`'s sponge deeper. Both draw their
bursts by the one schedule of :class:`_Bursts`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from ..rollout.station import Observation
from .experts import SqueezeExpert, WipeExpert


class _Bursts(ABC):
    """The burst schedule: while :meth:`_active` and :meth:`_touching`, a burst starts with
    probability ``rate`` per step; its extra (m) ramps by ``ramp`` a step up to a depth drawn
    from ``depth``, holds there for a number of steps drawn from ``length``, then drops to 0.
    A subclass says when a burst may run and how the extra changes the executed command."""

    #: The expert class a subclass perturbs.
    expert_type: type = object
    expert: Any

    def __init__(
        self,
        expert: Any,
        *,
        rate: float,
        depth: tuple[float, float],
        length: tuple[int, int],
        ramp: float,
        contact: float,
        seed: int,
    ) -> None:
        name = type(self).__name__
        if not isinstance(expert, self.expert_type):
            raise TypeError(
                f"{name} perturbs a {self.expert_type.__name__}, got {type(expert).__name__}"
            )
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"{name}: rate must be in [0, 1], got {rate}")
        if not 0.0 < depth[0] <= depth[1] or not 1 <= length[0] <= length[1] or ramp <= 0:
            raise ValueError(
                f"{name}: expected 0 < depth[0] <= depth[1], 1 <= length[0] <= length[1] "
                f"and ramp > 0; got depth {depth}, length {length}, ramp {ramp}"
            )
        self.expert, self.rate, self.depth, self.length = expert, rate, depth, length
        self.ramp, self.contact, self.seed = ramp, contact, seed
        self._episodes = 0
        #: Steps of this episode's bursts (executed command differs from the label).
        self.burst_steps: list[int] = []

    def reset(self, obs: Observation) -> None:
        self.expert.reset(obs)
        self._rng = np.random.default_rng((self.seed, self._episodes))
        self._episodes += 1
        self._t, self._extra, self._goal, self._left = 0, 0.0, 0.0, 0
        self._label: np.ndarray | None = None
        self.burst_steps = []

    def __call__(self, obs: Observation) -> np.ndarray:
        label = self.expert(obs)
        self._label = label
        active = self._active()
        idle = self._left == 0 and self._extra == 0.0 and active
        if idle and self._touching() and self._rng.random() < self.rate:
            self._goal = float(self._rng.uniform(*self.depth))
            self._left = int(self._rng.integers(self.length[0], self.length[1] + 1))
        if self._left > 0 and active:
            self._extra = min(self._goal, self._extra + self.ramp)
            if self._extra >= self._goal:  # at depth: count down the hold
                self._left -= 1
        else:  # released (or the expert moved on): the executed command is the expert's
            self._extra, self._left = 0.0, 0
        self._t += 1
        if self._extra == 0.0:
            return label
        self.burst_steps.append(self._t - 1)
        return self._perturbed(label, self._extra)

    def label(self) -> np.ndarray | None:
        """The expert's own command for the step just returned (the recorder stores it)."""
        return self._label

    @abstractmethod
    def _active(self) -> bool:
        """Whether the expert is in a phase a burst may start in or continue through."""

    @abstractmethod
    def _touching(self) -> bool:
        """Whether the contact a burst presses on is there (read only when one could start:
        the contact forces cost a solver query)."""

    @abstractmethod
    def _perturbed(self, label: np.ndarray, extra: float) -> np.ndarray:
        """The executed command: the expert's ``label`` pushed ``extra`` (m) further in."""


class SqueezeBursts(_Bursts):
    """DART-style noise on :class:`SqueezeExpert`'s gripper: demonstrations that go past the
    force window and recover, for policies that must learn what to do there.

    While the expert regulates the grip (its close phase, both gels above ``contact`` N), a
    burst starts with probability ``rate`` per step: the executed gripper command is the
    expert's, closed further by ``ramp`` more each step up to a depth drawn from ``depth``
    (m), held for a number of steps drawn from ``length``, then released. The expert feels the
    extra force and opens its own command; :meth:`label` returns that command, which the
    :class:`~tactile_zoo.rollout.Recorder` stores in place of the executed one. The draws are
    seeded (``seed`` and the episode's count), so a recording is reproducible.

    The defaults were set on 12 episodes of demo seed 0 (``benchmarks/sim_experiment.py
    --demo-bursts``): peaks of 6.0-16.8 N (the window is 5.5-6.5, the crush limit 9), 8 of 12
    episodes still succeed, 0-41 burst steps an episode.
    """

    expert_type = SqueezeExpert
    expert: SqueezeExpert

    def __init__(
        self,
        expert: SqueezeExpert,
        *,
        rate: float = 0.02,
        depth: tuple[float, float] = (0.0005, 0.005),
        length: tuple[int, int] = (2, 6),
        ramp: float = 0.001,
        contact: float = 0.3,
        seed: int = 0,
    ) -> None:
        super().__init__(
            expert, rate=rate, depth=depth, length=length, ramp=ramp, contact=contact, seed=seed
        )

    def _active(self) -> bool:
        return bool(self.expert._phase == "close")

    def _touching(self) -> bool:
        touch = self.expert.station.touch()
        return min(t.normal for t in touch.values()) >= self.contact

    def _perturbed(self, label: np.ndarray, extra: float) -> np.ndarray:
        action = label.copy()
        action[7] = max(0.0, action[7] - extra)
        return action


class PressBursts(_Bursts):
    """DART-style noise on :class:`WipeExpert`'s press: demonstrations that press past the
    force window and recover.

    While the touch expert presses or strokes and its gels feel the board (their summed normal
    force above its pre-contact baseline by more than ``contact`` N), a burst starts with
    probability ``rate`` per step: the executed joint targets put the TCP lower than the
    expert's own target by an extra that ramps by ``ramp`` a step up to a depth drawn from
    ``depth`` (m), holds for a number of steps drawn from ``length``, then is released. The
    expert's own target (its force loop feels the extra force and lifts) is what
    :meth:`label` returns and the recorder stores. The joints are solved by the expert's own
    inverse kinematics, which keeps no state, so the expert's script is not disturbed.

    The defaults were set on 12 episodes of demo seed 0 (the stain moving): peaks of
    7.2-22.5 N, median 16.6 (the window is 3-9 N, the limit 15), 4 of 12 episodes still
    succeed, at least 73% wiped, 0-28 burst steps an episode. At 0.5-3 mm ramping 0.5 mm a
    step the expert's own lift (up to 0.5 mm a step) cancelled most of each burst: peaks of at
    most 10.4 N.
    """

    expert_type = WipeExpert
    expert: WipeExpert
    #: The phases a burst may run in: the press onto the board and the strokes over it.
    PHASES = ("press", "stroke", "shift")

    def __init__(
        self,
        expert: WipeExpert,
        *,
        rate: float = 0.02,
        depth: tuple[float, float] = (0.001, 0.006),
        length: tuple[int, int] = (2, 6),
        ramp: float = 0.001,
        contact: float = 0.5,
        seed: int = 0,
    ) -> None:
        super().__init__(
            expert, rate=rate, depth=depth, length=length, ramp=ramp, contact=contact, seed=seed
        )
        if not expert.touch:  # blind, it would not feel the burst and lift
            raise ValueError("PressBursts: the expert must regulate on touch (touch=True)")

    def _active(self) -> bool:
        return self.expert._phase in self.PHASES

    def _touching(self) -> bool:
        expert = self.expert
        return bool(expert._press_z() - expert._baseline > self.contact)

    def _perturbed(self, label: np.ndarray, extra: float) -> np.ndarray:
        expert = self.expert
        lower = expert._tcp - np.array([0.0, 0.0, extra])
        action = label.copy()
        action[:7] = expert.ik.solve(expert._q, lower)
        return action


def make_bursts(expert: object, *, rate: float, seed: int = 0) -> SqueezeBursts | PressBursts:
    """The bursts for ``expert``'s task at their default depths: :class:`SqueezeBursts` for a
    :class:`SqueezeExpert`, :class:`PressBursts` for a :class:`WipeExpert` (so also a vase's).

    Raises:
        TypeError: an expert no burst perturbs (the press and insertion experts).
    """
    if isinstance(expert, SqueezeExpert):
        return SqueezeBursts(expert, rate=rate, seed=seed)
    if isinstance(expert, WipeExpert):
        return PressBursts(expert, rate=rate, seed=seed)
    raise TypeError(
        f"no DART-style bursts for a {type(expert).__name__}: they perturb a SqueezeExpert's "
        "grip (SqueezeBursts) or a WipeExpert's press (PressBursts)"
    )
