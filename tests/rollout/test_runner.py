"""The policy runner: training preprocessing, absolute clamped targets, holds when unsafe."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from tactile_zoo.act import ACTPolicy
from tactile_zoo.act.preprocess import ObservationPreprocessor
from tactile_zoo.data import EpisodeDataset
from tactile_zoo.rollout import (
    FakeClock,
    FakeStation,
    PolicyRunner,
    Recorder,
    StationSpec,
    fake_spec,
)
from tactile_zoo.transforms import for_encoder

from ..act.tiny import station_policy
from .conftest import Scripted

pytestmark = pytest.mark.usefixtures("one_thread")

NUM_BG = 3


@pytest.fixture()
def policy_spec() -> StationSpec:
    """Two joints and a gripper, a 24x32 camera and two 32x24 DIGIT-like sensors."""
    return fake_spec(
        {"wrist": (24, 32, 3)}, {"left": (32, 24, 3), "right": (32, 24, 3)}, num_joints=2
    )


def _policy(**config: Any) -> ACTPolicy:
    return station_policy(
        ("wrist",), action_dim=3, state_dim=3, num_background_frames=NUM_BG, **config
    )


def _frames(spec: StationSpec, t: int) -> dict[str, Any]:
    rng = np.random.default_rng(3)
    return {
        "images": {
            c: rng.integers(0, 256, (t, *s), dtype=np.uint8) for c, s in spec.cameras.items()
        },
        "tactile": {
            n: rng.integers(0, 256, (t, *s), dtype=np.uint8) for n, s in spec.tactile.items()
        },
        # A slow walk: a state jumping by more than max_step per step is held as unsafe.
        "state": np.cumsum(rng.uniform(-0.01, 0.01, (t, spec.state_dim)), axis=0).astype(
            np.float32
        ),
    }


class _Spy(ObservationPreprocessor):
    """The policy's own preprocessor, remembering what it gave the model at each step."""

    outputs: list[dict[str, torch.Tensor]]

    def __call__(self, raw_obs: Any, *, device: Any = None) -> dict[str, torch.Tensor]:
        out = super().__call__(raw_obs, device=device)
        self.outputs.append(out)
        return out


def test_preprocessing_equals_the_dataset_on_the_recorded_episode(
    policy_spec: StationSpec, tmp_path: Path
) -> None:
    steps = 6
    frames = _frames(policy_spec, NUM_BG + steps + 1)
    # Record the station's frames as a demonstration, then run the policy on the same frames.
    Recorder(FakeStation(policy_spec, clock=FakeClock(), **frames), tmp_path).record_episode(
        Scripted(policy_spec), NUM_BG + steps
    )
    policy = _policy()
    spy = object.__new__(_Spy)
    spy.__dict__.update(policy.preprocessor.__dict__, outputs=[])
    policy.preprocessor = spy
    log = PolicyRunner(policy, FakeStation(policy_spec, clock=FakeClock(), **frames)).run(steps)
    assert log.held_reason is None and log.num_steps == steps == len(spy.outputs)
    ds = EpisodeDataset(
        tmp_path,
        tactile_transform=functools.partial(
            for_encoder,
            policy.obs_encoder.tactile_encoder,  # type: ignore[arg-type]
            num_background_frames=NUM_BG,
        ),
        chunk_size=policy.config.chunk_size,
    )
    for i, out in enumerate(spy.outputs):
        # The recorder's step k holds the frame the runner sees at step k - NUM_BG: both
        # skip the reset frame, and the runner's first NUM_BG observations are the blanks.
        item = ds[(0, NUM_BG + i)]
        assert set(out) == {k for k in item if k.startswith("observation.")}
        for key, value in out.items():
            assert value.shape == (1, *item[key].shape), key
            torch.testing.assert_close(value[0], item[key], rtol=0, atol=1e-6, msg=key)


def test_a_delta_policy_commands_absolute_targets(policy_spec: StationSpec) -> None:
    policy = _policy(action_mode="delta")
    # Deltas of at most a few std_floor (1e-2): the targets must sit next to the state.
    policy.set_normalization(
        {
            "observation.state": {"mean": torch.zeros(3), "std": torch.ones(3)},
            "action": {"mean": torch.zeros(3), "std": torch.full((3,), 1e-3)},
        }
    )
    state = np.tile(np.array([1.0, -1.2, 0.5], np.float32), (20, 1))
    station = FakeStation(policy_spec, clock=FakeClock(), state=state)
    log = PolicyRunner(policy, station).run(5)
    assert log.held_reason is None
    raw = np.stack([s.raw_action for s in log.steps])  # type: ignore[misc]
    np.testing.assert_allclose(raw[:, :2], state[:5, :2], atol=0.05)  # joints: state + delta
    assert np.abs(raw[:, 2]).max() < 0.05  # the gripper command stays absolute
    np.testing.assert_allclose(np.stack(station.applied)[:, :2], raw[:, :2], atol=1e-12)


def test_holds_on_a_nan_action(policy_spec: StationSpec) -> None:
    policy = _policy()
    policy.action_mean.fill_(float("nan"))  # type: ignore[operator]  # e.g. broken normalisation statistics
    station = FakeStation(policy_spec, clock=FakeClock())
    log = PolicyRunner(policy, station).run(5)
    assert log.held_reason is not None and log.held_reason.startswith("non-finite action at step 0")
    assert station.applied == [] and station.holds == 1 and log.steps[-1].held


def test_holds_on_a_deadline_miss_streak(policy_spec: StationSpec) -> None:
    # Calls: reset, NUM_BG blanks, then the steps. Step 0 overruns alone (tolerated);
    # steps 3, 4, 5 overrun in a row.
    slow = [0.0] * (NUM_BG + 1) + [0.05, 0.0, 0.0, 0.05, 0.05, 0.05]
    station = FakeStation(policy_spec, clock=FakeClock(), observe_s=slow)
    log = PolicyRunner(_policy(), station, max_deadline_misses=3).run(20)
    assert [s.deadline_miss for s in log.steps] == [True, False, False, True, True, True]
    assert log.held_reason is not None and "3 deadline misses in a row" in log.held_reason
    assert station.holds == 1 and log.steps[-1].held and len(station.applied) == 6
    assert log.latencies()[0] == pytest.approx(0.05) and log.deadline_s == pytest.approx(1 / 30)


def test_holds_on_a_device_error(policy_spec: StationSpec) -> None:
    station = FakeStation(policy_spec, clock=FakeClock(), fail_at_step=NUM_BG + 1 + 3)
    log = PolicyRunner(_policy(), station).run(10)
    assert log.held_reason is not None
    assert log.held_reason.startswith("device error: station.observe(): FakeDeviceError")
    assert log.num_steps == 3 and len(station.applied) == 3 and station.holds == 1


def test_ctrl_c_holds_then_propagates(policy_spec: StationSpec) -> None:
    station = FakeStation(
        policy_spec, clock=FakeClock(), fail_at_step=NUM_BG + 2, fail_with=KeyboardInterrupt
    )
    with pytest.raises(KeyboardInterrupt):
        PolicyRunner(_policy(), station).run(10)
    assert station.holds == 1 and len(station.applied) == 1


def test_a_policy_that_does_not_fit_the_station_is_refused(policy_spec: StationSpec) -> None:
    other = fake_spec({"side": (24, 32, 3)}, {"left": (32, 24, 3)}, num_joints=3)
    with pytest.raises(ValueError, match=r"cameras \['wrist'\].*tactile sensors \['right'\]"):
        PolicyRunner(_policy(), FakeStation(other, clock=FakeClock()))
    rgb = fake_spec(
        policy_spec.cameras, policy_spec.tactile, num_joints=2, tactile_color_order="RGB"
    )
    with pytest.raises(ValueError, match="trained on BGR tactile frames"):
        PolicyRunner(_policy(), FakeStation(rgb, clock=FakeClock()))


class _Wrapped:
    """An ACTPolicy behind the RolloutPolicy members only: no ``preprocessor`` to reach into."""

    def __init__(self, policy: ACTPolicy) -> None:
        self._policy = policy
        self.cameras, self.tactile_sensors = policy.cameras, policy.tactile_sensors
        self.tactile_color_order = policy.tactile_color_order
        self.num_background_frames = policy.num_background_frames
        self.action_dim, self.state_dim = policy.action_dim, policy.state_dim
        self.blanks = 0

    @property
    def ready(self) -> bool:
        return self._policy.ready

    def add_blank(self, raw_obs: Any) -> bool:
        self.blanks += 1
        return self._policy.add_blank(raw_obs)

    def reset(self) -> None:
        self._policy.reset()

    def select_action(self, raw_obs: Any) -> Any:
        return self._policy.select_action(raw_obs)


def test_the_runner_uses_only_the_rollout_policy_members(policy_spec: StationSpec) -> None:
    wrapped = _Wrapped(_policy().eval())
    log = PolicyRunner(wrapped, FakeStation(policy_spec, clock=FakeClock())).run(3)
    assert log.num_steps == 3 and log.held_reason is None and wrapped.blanks == NUM_BG


def test_a_policy_without_the_protocol_members_is_refused_naming_them(
    policy_spec: StationSpec,
) -> None:
    class Partial:
        def reset(self) -> None: ...

        def select_action(self, raw_obs: Any) -> Any: ...

    with pytest.raises(TypeError, match=r"without \['cameras', 'tactile_sensors'.*'add_blank'\]"):
        PolicyRunner(Partial(), FakeStation(policy_spec, clock=FakeClock()))  # type: ignore[arg-type]
