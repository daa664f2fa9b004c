"""The Kalman estimate of the plant's parameters (controllers/estimation.py), on the model.

The plant here is the model itself (RK4 at 10 ms) with other parameters: the estimator must
find them from the motion alone and keep its bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers.estimation import ESTIMATED_PARAMETERS, ParameterEstimator
from brachiation_cosim.controllers.swing_planner import rk4_step


def _swing(plant: model.RobotParameters, samples: int, seed: int = 0):
    """States and torques of an open-loop swing of the plant under a smooth random torque."""
    rng = np.random.default_rng(seed)
    torques = 2.0 * np.sin(np.linspace(0, 6, samples) + rng.uniform(0, 3))
    states = [np.array(model.PAPER_START_STATE, dtype=float)]
    for u in torques:
        states.append(rk4_step(states[-1], u, 0.01, plant))
    return states, torques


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
