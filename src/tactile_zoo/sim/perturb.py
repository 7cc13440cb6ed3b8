"""Noise injected into scripted demonstrations, DART-style (Laskey et al., 2017): the station
executes a perturbed command while the recording keeps the expert's own correction, so a policy
sees states the expert never visits (a grip past the force window) labelled with the way back.

A perturbed source gives the :class:`~tactile_zoo.rollout.Recorder` both: ``source(obs)`` is the
command executed, ``source.label()`` the action stored (the recorder's ``label`` hook).
"""

from __future__ import annotations

import numpy as np

from ..rollout.station import Observation
from .experts import SqueezeExpert


class SqueezeBursts:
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
        if not isinstance(expert, SqueezeExpert):
            raise TypeError(
                f"SqueezeBursts perturbs a SqueezeExpert's grip, got {type(expert).__name__}"
            )
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"SqueezeBursts: rate must be in [0, 1], got {rate}")
        if not 0.0 < depth[0] <= depth[1] or not 1 <= length[0] <= length[1] or ramp <= 0:
            raise ValueError(
                "SqueezeBursts: expected 0 < depth[0] <= depth[1], 1 <= length[0] <= length[1] "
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
        expert = self.expert
        idle = self._left == 0 and self._extra == 0.0 and expert._phase == "close"
        if idle and self._touching() and self._rng.random() < self.rate:
            self._goal = float(self._rng.uniform(*self.depth))
            self._left = int(self._rng.integers(self.length[0], self.length[1] + 1))
        if self._left > 0 and expert._phase == "close":
            self._extra = min(self._goal, self._extra + self.ramp)
            if self._extra >= self._goal:  # at depth: count down the hold
                self._left -= 1
        else:  # released (or the expert moved on): the executed command is the expert's
            self._extra, self._left = 0.0, 0
        self._t += 1
        if self._extra == 0.0:
            return label
        self.burst_steps.append(self._t - 1)
        action = label.copy()
        action[7] = max(0.0, action[7] - self._extra)
        return action

    def _touching(self) -> bool:
        # Read only when a burst could start: the contact forces cost a solver query.
        touch = self.expert.station.touch()
        return min(t.normal for t in touch.values()) >= self.contact

    def label(self) -> np.ndarray | None:
        """The expert's own command for the step just returned (the recorder stores it)."""
        return self._label
