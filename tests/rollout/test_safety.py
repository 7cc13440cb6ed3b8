"""The safety invariants: every command a station receives, from the runner or the recorder,
against adversarial policies, sources and measured states (NaN, inf, jumps, out of range)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tactile_zoo.constants import STATE_KEY
from tactile_zoo.data import read_episode
from tactile_zoo.rollout import (
    FakeClock,
    FakeStation,
    InvalidActionError,
    PolicyRunner,
    Recorder,
    StationSpec,
    fake_spec,
)
from tactile_zoo.rollout.safety import STATE_TOLERANCE

SPEC = fake_spec({"wrist": (4, 4, 3)}, {"left": (4, 4, 3)}, num_joints=2, max_step=0.1)
JOINTS = 2


class LoggingStation(FakeStation):
    """A fake station remembering, for every command, the state observed just before it."""

    def __init__(self, spec: StationSpec, **kw: Any) -> None:
        super().__init__(spec, clock=FakeClock(), **kw)
        self.last_state: np.ndarray | None = None
        self.commands: list[tuple[np.ndarray, np.ndarray]] = []  # (state seen, command)

    def _observation(self) -> dict[str, Any]:
        obs = super()._observation()
        self.last_state = np.asarray(obs[STATE_KEY], np.float64).copy()
        return obs

    def apply(self, action: np.ndarray) -> None:
        # Recorded before the fake's own limit check, so a bad command is seen, not masked.
        assert self.last_state is not None
        self.commands.append((self.last_state.copy(), np.array(action, copy=True)))
        super().apply(action)


def assert_invariants(spec: StationSpec, commands: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """The invariants of rollout.safety, checked independently of CommandGuard."""
    low, high = np.array(spec.action_low), np.array(spec.action_high)
    step = np.array(spec.max_step)
    previous = None
    for i, (state, c) in enumerate(commands):
        assert c.shape == (spec.action_dim,) and c.dtype.kind == "f", (i, c)
        assert np.isfinite(c).all(), (i, c)
        assert ((c >= low) & (c <= high)).all(), (i, c)
        q = state[:JOINTS]  # joint_i is measured by state entry i
        assert np.isfinite(state).all(), (i, state)
        assert (
            (q >= low[:JOINTS] - STATE_TOLERANCE) & (q <= high[:JOINTS] + STATE_TOLERANCE)
        ).all()
        assert (np.abs(c[:JOINTS] - q) <= step[:JOINTS] + 1e-9).all(), (i, c, q)
        if previous is not None:
            assert (np.abs(c - previous) <= step + 1e-9).all(), (i, c, previous)
        previous = c


def unsafe(state: np.ndarray) -> bool:
    q = state[:JOINTS]
    return bool(
        not np.isfinite(state).all()
        or (q < np.array(SPEC.action_low[:JOINTS]) - STATE_TOLERANCE).any()
        or (q > np.array(SPEC.action_high[:JOINTS]) + STATE_TOLERANCE).any()
    )


class ScriptedPolicy:
    """Returns the given actions in turn (the runner needs only this much of a policy)."""

    def __init__(self, actions: list[Any]) -> None:
        self.actions = actions
        self.calls = 0
        # The RolloutPolicy members besides select_action and reset (no cameras or sensors).
        self.cameras: tuple[str, ...] = ()
        self.tactile_sensors: tuple[str, ...] = ()
        self.tactile_color_order = "BGR"
        self.num_background_frames = 1
        self.ready = True
        self.add_blank = lambda obs: True

    def reset(self) -> None:
        self.calls = 0

    def select_action(self, obs: Any) -> Any:
        a = self.actions[self.calls % len(self.actions)]
        self.calls += 1
        return a


class ScriptedSource:
    def __init__(self, actions: list[Any]) -> None:
        self.actions = actions
        self.calls = 0

    def reset(self, obs: Any) -> None:
        self.calls = 0

    def __call__(self, obs: Any) -> Any:
        a = self.actions[self.calls % len(self.actions)]
        self.calls += 1
        return a


_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e9, -1e9, 2.8, -2.8, 2.9, 0.0, 1.0, np.nan, np.inf, -np.inf]),
    st.floats(-3.0, 3.0),
)
_ACTIONS = st.lists(st.lists(_VALUE, min_size=3, max_size=3), min_size=1, max_size=10)


@st.composite
def _states(draw: st.DrawFn) -> np.ndarray:
    """Measured states: a smooth walk with glitches (NaN, inf, jumps, readings off the limits)."""
    n = draw(st.integers(2, 12))
    q = np.zeros((n, 3))
    q[0, :JOINTS] = draw(st.lists(st.floats(-2.8, 2.8), min_size=JOINTS, max_size=JOINTS))
    for t in range(1, n):
        q[t] = q[t - 1] + draw(st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3))
    for _ in range(draw(st.integers(0, 3))):
        t, j = draw(st.integers(0, n - 1)), draw(st.integers(0, 2))
        q[t, j] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf, 3.5, -3.5, 1e9])
            | st.floats(-2.8, 2.8)  # a jump inside the limits
        )
    return q.astype(np.float32)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions=_ACTIONS, states=_states())
def test_runner_commands_satisfy_the_invariants(
    actions: list[list[float]], states: np.ndarray
) -> None:
    station = LoggingStation(SPEC, state=states)
    num_steps = 12
    log = PolicyRunner(ScriptedPolicy([np.array([a]) for a in actions]), station).run(num_steps)
    assert_invariants(SPEC, station.commands)
    # The states the steps observe: reset, one blank, then one per step (cycling).
    seen = [states[(2 + k) % len(states)] for k in range(num_steps)]
    first_unsafe = next((k for k, s in enumerate(seen) if unsafe(s)), None)
    if first_unsafe is not None:
        assert len(station.commands) <= first_unsafe
    if log.held_reason is not None:
        assert station.holds == 1 and log.steps[-1].held
        assert len(station.commands) == len(log.steps) - 1
    else:
        assert station.holds == 0 and len(station.commands) == num_steps
    if first_unsafe is not None and len(station.commands) == first_unsafe:
        assert str(log.held_reason).startswith(f"unsafe measured state at step {first_unsafe}")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(actions=_ACTIONS, states=_states())
def test_recorder_commands_satisfy_the_invariants_and_are_what_it_stores(
    actions: list[list[float]], states: np.ndarray, tmp_path_factory: pytest.TempPathFactory
) -> None:
    root = tmp_path_factory.mktemp("rec")
    station = LoggingStation(SPEC, state=states)
    rec = Recorder(station, root, max_age_s=1.0).record_episode(
        ScriptedSource([np.array(a) for a in actions]), 10
    )
    assert_invariants(SPEC, station.commands)
    applied = np.array([c for _, c in station.commands]).reshape(-1, 3)
    if rec.num_written:
        assert rec.path is not None
        if rec.complete:
            stored = read_episode(rec.path).action
        else:
            import h5py

            with h5py.File(rec.path, "r") as f:
                stored = f["action"][()]
        # The file holds exactly what the station received (float32).
        np.testing.assert_array_equal(stored, applied.astype(np.float32))
    if not rec.complete:
        assert station.holds == 1
        assert rec.interrupted_by is not None


def test_an_inf_joint_reading_on_the_first_step_holds_instead_of_reaching_the_limit() -> None:
    # The audit's case: an inf reading used to make the first command the joint's limit.
    states = np.array([[0, 0, 0], [0, 0, 0], [np.inf, 0, 0]], np.float32)
    station = LoggingStation(SPEC, state=states)
    log = PolicyRunner(ScriptedPolicy([np.array([[2.8, 0, 0]])]), station).run(5)
    assert station.commands == [] and station.holds == 1
    assert str(log.held_reason).startswith("unsafe measured state at step 0: non-finite")


def test_a_nan_reading_holds_and_is_never_sent() -> None:
    states = np.array([[0, 0, 0]] * 4 + [[np.nan, 0, 0]], np.float32)
    station = LoggingStation(SPEC, state=states)
    log = PolicyRunner(ScriptedPolicy([np.array([0.0, 0.0, 0.5])]), station).run(10)
    assert len(station.commands) == 2 and station.holds == 1  # steps 0, 1; step 2 reads NaN
    assert str(log.held_reason).startswith("unsafe measured state at step 2")


def test_a_reading_that_jumps_holds() -> None:
    states = np.array([[0, 0, 0]] * 3 + [[1.5, 0, 0]], np.float32)
    station = LoggingStation(SPEC, state=states)
    log = PolicyRunner(ScriptedPolicy([np.array([1.5, 0.0, 0.5])]), station).run(10)
    assert len(station.commands) == 1 and station.holds == 1
    assert str(log.held_reason).startswith("measured state jumped at step 1: joint_0")


_BAD_SHAPES = [(2, 4), (4, 2), (8, 1), (1, 1, 8), (1, 8, 1), (16,), (7,), ()]


@pytest.mark.parametrize("shape", _BAD_SHAPES)
def test_actions_of_another_shape_are_refused(shape: tuple[int, ...]) -> None:
    spec = fake_spec({"wrist": (4, 4, 3)}, {"left": (4, 4, 3)}, num_joints=7)
    station = FakeStation(spec, clock=FakeClock())
    with pytest.raises(InvalidActionError, match=r"expected one \(8,\) or \(1, 8\) action"):
        PolicyRunner(ScriptedPolicy([np.zeros(shape)]), station).run(3)
    assert station.applied == [] and station.holds == 1


@pytest.mark.parametrize(
    "action",
    [
        np.array(["0.1"] * 3),
        np.array([0.1, 0.2, 0.5]) + 1e-3j,
        np.array([0.1, 0.2, 0.5], dtype=object),
        np.array([True, False, True]),
        ["0.1", "0.2", "0.5"],
    ],
    ids=["str", "complex", "object", "bool", "list of str"],
)
def test_actions_of_a_non_real_dtype_are_refused(action: Any, tmp_path: Path) -> None:
    station = FakeStation(SPEC, clock=FakeClock())
    with pytest.raises(InvalidActionError, match="expected real numbers"):
        PolicyRunner(ScriptedPolicy([action]), station).run(3)
    assert station.applied == [] and station.holds == 1
    # The recorder refuses it the same way: nothing applied, the episode interrupted.
    station = FakeStation(SPEC, clock=FakeClock())
    rec = Recorder(station, tmp_path).record_episode(ScriptedSource([action]), 3)
    assert not rec.complete and "InvalidActionError" in str(rec.interrupted_by)
    assert station.applied == [] and station.holds == 1


def test_a_torch_action_of_one_row_is_accepted() -> None:
    torch = pytest.importorskip("torch")
    station = FakeStation(SPEC, clock=FakeClock())
    log = PolicyRunner(ScriptedPolicy([torch.tensor([[1.4, -1.4, 0.5]])]), station).run(2)
    assert log.held_reason is None and len(station.applied) == 2


def test_the_recorder_clamps_an_out_of_limit_source_and_stores_the_clamped_command(
    tmp_path: Path,
) -> None:
    # The audit's case: a source returning 1e9 reached the station and was stored.
    station = LoggingStation(SPEC)
    rec = Recorder(station, tmp_path).record_episode(ScriptedSource([np.full(3, 1e9)]), 6)
    assert rec.complete and rec.clamped_steps == list(range(6))
    assert_invariants(SPEC, station.commands)
    applied = np.array([c for _, c in station.commands])
    assert applied.max() <= 2.8
    # Joints ramp by max_step per step from the start state (the middle: 0), gripper at 1.
    np.testing.assert_allclose(applied[:, 0], 0.1 * np.arange(1, 7), atol=1e-6)
    assert rec.path is not None
    np.testing.assert_array_equal(read_episode(rec.path).action, applied.astype(np.float32))
