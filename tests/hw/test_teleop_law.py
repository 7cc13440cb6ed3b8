"""The bilateral law (paper eq. 1-2) as a pure function: exact inside the limits, limits kept."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tactile_zoo.hw import TeleopConfig, bilateral_law
from tactile_zoo.hw.franka import FR3_HOME, FR3_Q_MAX, FR3_Q_MIN

vec = arrays(np.float64, 7, elements=st.floats(-10, 10, allow_nan=False))
joint = arrays(np.float64, 7, elements=st.floats(-3.2, 4.6, allow_nan=False))


def test_inside_the_limits_it_is_exactly_the_paper_law() -> None:
    cfg = TeleopConfig(feedback_gain=1.25)
    q_fol = np.asarray(FR3_HOME)
    q_lead = q_fol + 0.01 * np.arange(7)
    dq = 0.05 * np.ones(7)
    tau_ext = np.array([1.0, -2.0, 0.5, 0.0, 0.3, -0.2, 0.1])
    cmd = bilateral_law(q_lead, q_fol, dq, tau_ext, cfg)
    kp, kd = np.asarray(cfg.kp), np.asarray(cfg.kd)
    np.testing.assert_allclose(cmd.follower_torque, kp * (q_lead - q_fol) - kd * dq)
    np.testing.assert_allclose(cmd.leader_torque, -1.25 * tau_ext)
    np.testing.assert_allclose(cmd.follower_target, q_lead)


@given(
    q_lead=joint,
    q_fol=joint,
    dq=vec,
    tau_ext=arrays(np.float64, 7, elements=st.floats(-200, 200, allow_nan=False)),
    gain=st.floats(1.0, 1.5),
)
def test_limits_are_always_respected(q_lead, q_fol, dq, tau_ext, gain) -> None:
    cfg = TeleopConfig(feedback_gain=gain, follower_torque_limit=(40.0,) * 4 + (8.0,) * 3)
    cmd = bilateral_law(q_lead, q_fol, dq, tau_ext, cfg)
    assert (np.abs(cmd.follower_torque) <= np.asarray(cfg.follower_torque_limit) + 1e-9).all()
    assert (np.abs(cmd.leader_torque) <= np.asarray(cfg.leader_torque_limit) + 1e-9).all()
    assert (cmd.follower_target >= np.asarray(FR3_Q_MIN) - 1e-12).all()
    assert (cmd.follower_target <= np.asarray(FR3_Q_MAX) + 1e-12).all()
    # The spring term of the sent target stays within the torque limit ...
    spring = np.asarray(cfg.kp) * (cmd.follower_target - np.clip(q_fol, FR3_Q_MIN, FR3_Q_MAX))
    assert (np.abs(spring) <= np.asarray(cfg.follower_torque_limit) + 1e-6).all()
    # ... and never pushes a joint that is over the velocity limit further along its motion.
    fast = np.abs(dq) > np.asarray(cfg.velocity_limit)
    assert (cmd.follower_torque[fast] * dq[fast] <= 1e-9).all()
    # The feedback points against the follower's external torque.
    assert (cmd.leader_torque * tau_ext <= 0).all()


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("feedback_gain", 0.9, r"G_h must be in \[1.0, 1.5\]"),
        ("feedback_gain", 1.6, "G_h"),
        ("kp", (1.0,) * 6, "7 finite"),
        ("kp", (0.0,) * 7, "> 0"),
        ("kd", (-1.0,) * 7, ">= 0"),
        ("follower_torque_limit", (100.0,) * 7, "at most the FR3"),
        ("rate_hz", 0.0, "positive"),
    ],
)
def test_config_is_validated(field, value, match) -> None:
    with pytest.raises(ValueError, match=match):
        TeleopConfig(**{field: value})


def test_bad_input_names_the_argument() -> None:
    with pytest.raises(ValueError, match="dq_fol"):
        bilateral_law(np.zeros(7), np.zeros(7), [np.nan] * 7, np.zeros(7), TeleopConfig())
