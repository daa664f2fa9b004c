"""The Kalman estimate of the plant's parameters (controllers/estimation.py), on the model.

The plant here is the model itself (RK4 at 10 ms) with other parameters: the estimator must
find them from the motion alone and keep its bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers.discrete_model import rk4_step
from brachiation_cosim.controllers.estimation import (
    ESTIMATED_PARAMETERS,
    JointEstimator,
    ParameterEstimator,
    _through_grasp,
)


def _swing(plant: model.RobotParameters, samples: int, seed: int = 0):
    """States and torques of an open-loop swing of the plant under a smooth random torque."""
    rng = np.random.default_rng(seed)
    torques = 2.0 * np.sin(np.linspace(0, 6, samples) + rng.uniform(0, 3))
    states = [np.array(model.PAPER_START_STATE, dtype=float)]
    for u in torques:
        states.append(rk4_step(states[-1], u, 0.01, plant))
    return states, torques


def _both_estimators(nominal, start, measured, torques):
    """The joint filter (from the known start) and the windowed estimator fed one swing."""
    joint = JointEstimator(nominal, 0.01)
    joint.start(start)
    windows = ParameterEstimator(nominal, 0.01)
    for k, u in enumerate(torques):
        windows.observe(measured[k], u)
        joint.update(measured[k + 1], u)
    return joint, windows


def test_a_noise_free_swing_identifies_every_parameter():
    nominal = model.RobotParameters()
    plant = nominal.with_values(m1=1.07, m2=1.85, m3=0.94, l=0.51, fv1=0.0, fv2=0.025, fv3=0.02)
    estimator = ParameterEstimator(nominal, 0.01, window=10, angle_std=0.0, rate_std=0.0)
    states, torques = _swing(plant, 100)
    for x, u in zip(states, np.append(torques, 0.0), strict=True):
        estimator.observe(x, u)
    assert estimator.updates == 10 == len(estimator.history)
    found = estimator.parameters()
    for name in ESTIMATED_PARAMETERS:
        assert getattr(found, name) == pytest.approx(getattr(plant, name), abs=2e-3, rel=2e-3)
    # The posterior is far narrower than the prior.
    assert estimator.standard_deviations()["m2"] < 0.1 * 0.058 * nominal.m2


def test_the_estimate_stays_within_its_bounds():
    nominal = model.RobotParameters()
    estimator = ParameterEstimator(nominal, 0.01, window=5)
    start = np.array(model.PAPER_START_STATE, dtype=float)
    # A measurement the model cannot explain at all (a jump of 1 rad/s): the estimate moves,
    # but no mass or length leaves [0.5, 4] x nominal and no friction goes negative.
    for _ in range(5):
        estimator._update(start, np.zeros(5), start + np.r_[0, 0, 0, 1.0, -1.0, 1.0])
    values = estimator.mean
    nominal_values = np.array([getattr(nominal, n) for n in ESTIMATED_PARAMETERS])
    assert np.all(values[:4] >= 0.5 * nominal_values[:4] - 1e-12)
    assert np.all(values[:4] <= 4.0 * nominal_values[:4] + 1e-12)
    assert np.all(values[4:] >= 0.0)


def test_a_window_must_hold_a_sample():
    with pytest.raises(ValueError, match="window"):
        ParameterEstimator(model.RobotParameters(), 0.01, window=0)


def test_the_joint_filter_identifies_every_parameter_from_the_known_start():
    nominal = model.RobotParameters()
    plant = nominal.with_values(m1=1.07, m2=1.85, m3=0.94, l=0.51, fv1=0.0, fv2=0.025, fv3=0.02)
    # Noise-free measurements, but the filter assumes the campaigns' noise (1e-3 rad,
    # 1e-2 rad/s): an EKF told its measurements are exact trusts its linearisation too much.
    estimator = JointEstimator(nominal, 0.01)
    states, torques = _swing(plant, 100)
    estimator.start(states[0])
    for x, u in zip(states[1:], torques, strict=True):
        filtered = estimator.update(x, u)
    np.testing.assert_allclose(filtered, states[-1], atol=1e-3)
    found = estimator.parameters()
    for name in ESTIMATED_PARAMETERS:
        assert getattr(found, name) == pytest.approx(getattr(plant, name), abs=2e-3, rel=2e-3)
    assert len(estimator.history) == 10  # one entry every 10 samples


def test_with_noise_the_joint_filter_beats_the_windows():
    # The same noisy swing: the filter that uses the known start and every sample once is
    # closer to the plant than the one that restarts each window from a noisy measurement.
    nominal = model.RobotParameters()
    plant = nominal.with_values(m2=2.15, l=0.51, fv1=0.02, fv2=0.02, fv3=0.02)
    states, torques = _swing(plant, 100, seed=1)
    rng = np.random.default_rng(5)
    noise = np.r_[np.full(3, 1e-3), np.full(3, 1e-2)]
    measured = [x + noise * rng.standard_normal(6) for x in states]
    joint, windows = _both_estimators(nominal, states[0], measured, torques)

    def error(estimate):
        return max(abs(getattr(estimate, n) - getattr(plant, n)) / getattr(plant, n)
                   for n in ("m1", "m2", "m3", "l"))

    assert error(joint.parameters()) < 0.5 * error(windows.parameters())
    assert joint.parameters().l == pytest.approx(plant.l, rel=2e-3)


def test_after_a_grasp_the_arms_swap_roles_in_both_estimators():
    nominal = model.RobotParameters()
    plant = nominal.with_values(m1=1.07, m3=0.94, fv1=0.0, fv3=0.02)
    states, torques = _swing(plant, 60)
    joint, windows = _both_estimators(nominal, states[0], states, torques)
    for estimator in (joint, windows):
        before = estimator.parameters()
        std = estimator.standard_deviations()
        if estimator is joint:
            # Through a grasp: the correction by the first measurement moves the parameters
            # a little (they correlate with the state), the roles swap all the same.
            x, u, capture_height = _crossing(nominal)
            measured = _captured(x, u, nominal, capture_height)
            estimator.mean[:6] = x
            estimator.through_grasp(measured, u)
            tolerance = {"rtol": 1e-3, "atol": 1e-4}
        else:
            estimator.swap_arms()
            tolerance = {"rtol": 0.0}
        after = estimator.parameters()
        np.testing.assert_allclose([after.m1, after.m3, after.fv1, after.fv3],
                                   [before.m3, before.m1, before.fv3, before.fv1], **tolerance)
        np.testing.assert_allclose([after.m2, after.l, after.fv2],
                                   [before.m2, before.l, before.fv2], **tolerance)
        swapped = estimator.standard_deviations()
        np.testing.assert_allclose([swapped["m1"], swapped["fv3"]], [std["m3"], std["fv1"]],
                                   rtol=0.05 if estimator is joint else 0.0)


def _captured(x, u, params: model.RobotParameters, capture_height: float, h: float = 0.01):
    """The state at the end of the 10 ms step from ``x`` in which the gripper is captured
    where the model's gripper rises to ``capture_height`` (bisection on the time, to 1e-12
    s), or at the end of the step if it stays below."""

    def height(tau: float) -> float:
        state = rk4_step(x, u, tau, params) if tau > 0.0 else x
        return float(model.gripper_position(state[:3], params)[1]) - capture_height

    low, high = 0.0, h
    if height(high) < 0.0:
        low = high
    while high - low > 1e-12:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if height(middle) < 0.0 else (low, middle)
    return _through_grasp(x, u, h, params, high)


def _crossing(params: model.RobotParameters):
    """A state whose free gripper rises through the capture height (1 mm below the line)
    within the next 10 ms step, near a target 0.9 m away: 0.5 mm below it at 0.15 m/s, the
    body turning at 2 rad/s; the torque over the step and the capture height (m)."""
    theta1, theta3 = model.arm_pose(np.array([0.898, -1.5e-3]), params)
    theta = np.array([theta1, 1.1, theta3])
    jacobian = model.gripper_jacobian(theta, params)
    body = 2.0
    arms = np.linalg.solve(jacobian[:, [0, 2]], np.array([0.0, 0.15]) - jacobian[:, 1] * body)
    return np.r_[theta, arms[0], body, arms[1]], 0.5, -1e-3


def test_through_a_grasp_the_filter_keeps_what_it_knew_of_the_state():
    # The filter's gripper 0.2 mm below the plant's (its height error near the line), the
    # plant captured within the step. Predicted through the grasp at the capture time that
    # fits the first measurement after it, the filtered state is within a fraction of that
    # measurement's error (measured: 0.4 against 1.1 mrad, 11 against 18 mrad/s); at the
    # time its own height implies (its gripper does not reach the capture height within the
    # step) the rates after the impact are off by
    # twice as much (measured: 0.019 against 0.010 rad/s).
    params = model.RobotParameters()
    x, u, capture_height = _crossing(params)
    truth = _captured(x, u, params, capture_height)
    # 0.2 mm lower at the gripper: the free arm turned back a little.
    low = x.copy()
    low[2] -= 2e-4 / (params.l * abs(np.cos(x[0] + x[2])) + 1e-9)
    naive = _captured(low, u, params, capture_height)
    rng = np.random.default_rng(3)
    noise = np.r_[np.full(3, 1e-3), np.full(3, 1e-2)]
    filtered_error, measured_error = [], []
    for _ in range(20):
        estimator = JointEstimator(params, 0.01)
        estimator.start(low)
        estimator.covariance[:6, :6] = np.diag(np.r_[np.full(3, 3e-4), np.full(3, 3e-3)] ** 2)
        measured = truth + rng.normal(0.0, noise)
        filtered_error.append(estimator.through_grasp(measured, u) - truth)
        measured_error.append(measured - truth)
    filtered = np.sqrt(np.mean(np.square(filtered_error), axis=0))
    measured = np.sqrt(np.mean(np.square(measured_error), axis=0))
    assert np.all(filtered[:3] < 0.5 * measured[:3]), (filtered, measured)
    assert np.linalg.norm(filtered[3:]) < 0.7 * np.linalg.norm(measured[3:]), (filtered, measured)
    assert np.max(np.abs(naive[3:] - truth[3:])) > 1.5 * np.max(filtered[3:])


def _z_scores(plant, clip_friction_at_zero: bool, seeds: int = 8) -> np.ndarray:
    """RMS over noise seeds of the joint filter's parameter errors in its own standard
    deviations, after a 0.9 s swing of ``plant`` from the known start: (7,)."""
    nominal = model.RobotParameters()
    states, torques = _swing(plant, 90)
    true = np.array([getattr(plant, name) for name in ESTIMATED_PARAMETERS])
    scores = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        estimator = JointEstimator(nominal, 0.01)
        if clip_friction_at_zero:
            estimator._lower[4:] = 0.0
        estimator.start(states[0])
        for k, u in enumerate(torques):
            noise = np.r_[rng.normal(0.0, 1e-3, 3), rng.normal(0.0, 1e-2, 3)]
            estimator.update(states[k + 1] + noise, u)
        std = np.sqrt(np.diag(estimator.covariance)[6:])
        scores.append((estimator.mean[6:] - true) / std)
    return np.sqrt(np.mean(np.square(scores), axis=0))


def test_on_a_plant_without_friction_the_joint_filter_stays_consistent():
    # Longer arms and no friction, from the stretched start (the campaigns draw friction
    # x0-3). The frictions' estimates may pass below zero: every parameter's error stays
    # within ~1 of its standard deviation (1.07 at most, measured); clipped at zero, the
    # mean leaves its covariance behind and the masses are off by 4.5 (measured). The
    # planner still gets no negative friction.
    plant = model.RobotParameters().with_values(l=0.52, fv1=0.0, fv2=0.0, fv3=0.0)
    assert _z_scores(plant, clip_friction_at_zero=False).max() < 2.0
    assert _z_scores(plant, clip_friction_at_zero=True).max() > 3.0
    estimator = JointEstimator(model.RobotParameters(), 0.01)
    estimator.mean[10:] = -0.004
    assert [getattr(estimator.parameters(), name) for name in ("fv1", "fv2", "fv3")] == [0.0] * 3


def test_an_estimate_may_hold_a_negative_friction_and_a_model_may_not():
    estimate = model.RobotParameters().with_estimate(fv1=-0.002, fv2=0.003)
    assert (estimate.fv1, estimate.fv2, estimate.fv3) == (-0.002, 0.003, 0.01)
    with pytest.raises(ValueError, match="fv1 must be non-negative"):
        model.RobotParameters().with_values(fv1=-0.002)
    with pytest.raises(ValueError, match="m2 must be positive"):
        model.RobotParameters().with_estimate(m2=-1.0, fv1=-0.002)


def test_a_torque_written_late_is_filtered_as_the_two_torques_it_was():
    # Applied when computed, each torque follows the previous one after a computing time
    # of 0.3-3 ms. Told how long the previous one stayed on, the filter's model is the plant's
    # (two RK4 steps: its state error here is 0); fed only the step's mean torque it is off by
    # ~1e-4 rad/s a step where the torque changes by ~5 N m, and its state error reaches
    # 1e-2 (in a closed loop at 1.8 l its parameters drifted 9-20 standard deviations).
    nominal = model.RobotParameters()
    rng = np.random.default_rng(3)
    torques = rng.uniform(-6.0, 6.0, 90)  # a jumpy torque, as the MPC's near the line
    held_times = rng.uniform(3e-4, 3e-3, torques.size)
    states = [np.array(model.PAPER_START_STATE, dtype=float)]
    held = 0.0
    for u, d in zip(torques, held_times, strict=True):
        states.append(rk4_step(rk4_step(states[-1], held, d, nominal), u, 0.01 - d, nominal))
        held = u
    split, mean = JointEstimator(nominal, 0.01), JointEstimator(nominal, 0.01)
    split.start(states[0])
    mean.start(states[0])
    held = 0.0
    split_error, mean_error = [], []
    for k, (u, d) in enumerate(zip(torques, held_times, strict=True)):
        share = d / 0.01
        split.update(states[k + 1], u, held, d)
        mean.update(states[k + 1], share * held + (1.0 - share) * u)
        split_error.append(np.abs(split.state - states[k + 1]).max())
        mean_error.append(np.abs(mean.state - states[k + 1]).max())
        held = u
    assert max(split_error) < 1e-6
    assert max(mean_error) > 1e-5
    for name in ("m1", "m2", "m3", "l"):
        assert getattr(split.parameters(), name) == pytest.approx(getattr(nominal, name),
                                                                  rel=1e-4)
