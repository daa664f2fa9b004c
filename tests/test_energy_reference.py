"""The minimum-energy reference transfer (CasADi + IPOPT): model, solutions, cache, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from brachiation_cosim import model
from brachiation_cosim.analysis import energy_reference as er
from brachiation_cosim.controllers.discrete_model import rk4_step
from brachiation_cosim.model import RobotParameters

NOMINAL = RobotParameters()
# Re-simulated with solve_ivp instead of the NLP's one RK4 step per 10 ms, an optimal torque
# sequence ends <= 5e-6 m and <= 3e-5 m/s away from the RK4 prediction (measured at 2 l,
# 1.8 l and 1.6 l). The optimum sits on the criterion's boundary, so the exact path may
# exceed it by that much; the slacks allow ~100x the measured gap and stay far below the
# criterion itself (1 cm, 0.1 m/s).
DISTANCE_SLACK_M = 5e-4
SPEED_SLACK_M_S = 2e-3
# The gripper height is constrained at the samples only; between them the exact path stayed
# >= 0.1 mm below the capture height (measured), and may not rise more than this above it.
HEIGHT_SLACK_M = 2e-4


@pytest.fixture(scope="module")
def cache_home(tmp_path_factory: pytest.TempPathFactory):
    """A private cache directory for the module (the user's cache is left alone)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def solutions(cache_home) -> dict[str, er.EnergyReference]:
    """Both objectives at 2 l and the torque_squared one at 1.8 l, nominal plant, 1.0 s."""
    return {
        "torque_squared": er.minimum_energy_transfer(NOMINAL, 1.0, objective="torque_squared"),
        "energy": er.minimum_energy_transfer(NOMINAL, 1.0, objective="energy"),
        "bent": er.minimum_energy_transfer(NOMINAL, 0.9, objective="torque_squared"),
    }


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    theta = rng.uniform(-math.pi, math.pi, (n, 3))
    omega = rng.uniform(-8.0, 8.0, (n, 3))
    return np.hstack([theta, omega])


def test_casadi_dynamics_equal_the_model() -> None:
    rng = np.random.default_rng(3)
    f = er.casadi_dynamics()
    params = NOMINAL.with_values(m2=2.3, fv1=0.05, fv3=0.2, l=0.45)
    for x in _random_states(rng, 50):
        u = rng.uniform(-30.0, 30.0)
        got = np.asarray(f(x, u, params.physical)).ravel()
        want = model.state_derivative(x, u, params)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


def test_casadi_rk4_step_equals_the_numpy_step() -> None:
    rng = np.random.default_rng(4)
    step = er.casadi_rk4_step(0.01)
    for x in _random_states(rng, 20):
        u = rng.uniform(-30.0, 30.0)
        got = np.asarray(step(x, u, NOMINAL.physical)).ravel()
        want = rk4_step(x, u, 0.01, NOMINAL)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12)


def _resimulate(result: er.EnergyReference) -> tuple[np.ndarray, float]:
    """Exact path under the held torques: states at every sample, and the highest gripper
    point between the arming sample and the last sample."""
    params = RobotParameters(**result.settings["params"])
    h = result.settings["sample_time"]
    k_arm = round(result.settings["arm_time"] / h)
    x = result.states[0].copy()
    states = [x]
    highest = -math.inf
    for k, u in enumerate(result.torque):
        sol = solve_ivp(
            lambda _t, y, u=u: model.state_derivative(y, u, params),
            (0.0, h),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-12,
            dense_output=True,
        )
        x = sol.y[:, -1]
        states.append(x)
        if k_arm <= k < len(result.torque) - 1:
            inner = sol.sol(np.linspace(0.0, h, 11))
            highest = max(highest, float(np.max(model.gripper_position(inner[:3], params)[1])))
    return np.array(states), highest


@pytest.mark.parametrize("name", ["torque_squared", "energy", "bent"])
def test_optimum_meets_the_grasp_criterion_when_resimulated(solutions, name) -> None:
    result = solutions[name]
    assert result.converged, result.message
    s = result.settings
    params = RobotParameters(**s["params"])
    states, highest = _resimulate(result)
    end = states[-1]
    pos = model.gripper_position(end[:3], params)
    vel = model.gripper_velocity(end, params)
    assert math.hypot(pos[0] - s["target_dx"], pos[1]) <= s["success_distance_m"] + DISTANCE_SLACK_M
    assert math.hypot(*vel) <= s["success_speed_m_s"] + SPEED_SLACK_M_S
    assert abs(pos[1] + s["capture_tolerance"]) <= DISTANCE_SLACK_M
    assert vel[1] >= -SPEED_SLACK_M_S
    assert highest <= -s["capture_tolerance"] + HEIGHT_SLACK_M  # no early grasp
    assert np.max(np.abs(result.torque)) <= s["tau_max"] + 1e-6
    assert np.max(np.abs(states[:, :3])) <= math.pi + 1e-3
    # The reported energy is the project's measure on the solution's own nodes.
    w2 = result.states[:, 4]
    h = s["sample_time"]
    energy = np.sum(0.5 * h * (np.abs(result.torque * w2[:-1]) + np.abs(result.torque * w2[1:])))
    assert result.energy_J == pytest.approx(energy, rel=1e-12)


def test_energy_objective_spends_no_more_energy(solutions) -> None:
    assert solutions["energy"].energy_J <= solutions["torque_squared"].energy_J
    # The scratch study's numbers at 2 l (the criterion there was 0.05 m/s, here 0.1 m/s).
    assert solutions["torque_squared"].energy_J < 1.5
    assert solutions["energy"].energy_J < 0.01


def test_cache_returns_the_same_result_without_ipopt(solutions, monkeypatch) -> None:
    def no_solve(*_args, **_kwargs):
        raise AssertionError("IPOPT called although the result is cached")

    monkeypatch.setattr(er, "_solve", no_solve)
    again = er.minimum_energy_transfer(NOMINAL, 1.0, objective="energy")
    first = solutions["energy"]
    assert again.cached and not first.cached
    assert again == first.__class__(**{**first.__dict__, "cached": True})
    assert np.array_equal(again.torque, first.torque)
    assert np.array_equal(again.states, first.states)
    assert again.wall_time_s == first.wall_time_s
    assert not list(er.cache_directory().glob("*.tmp"))  # atomic writes leave nothing behind
    metrics = er.reference_metrics(NOMINAL, 1.0)
    assert metrics["energy_reference_J"] == pytest.approx(first.energy_J)
    assert metrics["energy_reference"]["objective"] == "energy"


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"target_dx": 1.2}, "target_dx"),
        ({"target_dx": 0.0}, "target_dx"),
        ({"duration": -1.0}, "duration"),
        ({"duration": 1.005}, "duration"),
        ({"sample_time": 0.0}, "sample_time"),
        ({"objective": "time"}, "objective"),
        ({"tau_max": -1.0}, "tau_max"),
        ({"start_state": [0.0, 0.0]}, "start_state"),
        ({"substeps": 0}, "substeps"),
    ],
)
def test_bad_input_raises_a_one_line_value_error(cache_home, kwargs, argument) -> None:
    kwargs = {"target_dx": 1.0, **kwargs}
    with pytest.raises(ValueError, match=argument) as info:
        er.minimum_energy_transfer(NOMINAL, **kwargs)
    assert "\n" not in str(info.value)
