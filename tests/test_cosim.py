"""The co-simulation master with the plant FMU, and the paper's LMPC against the FMU."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers.base import ControllerStats, Measurement
from brachiation_cosim.controllers.paper_lmpc import PaperLMPC
from brachiation_cosim.cosim import STATE_NAMES, FMUPlant, run_closed_loop
from brachiation_cosim.errors import ConfigError


class ConstantTorque:
    """A trivial controller: a fixed torque (for checks of the master itself)."""

    def __init__(self, torque: float = 0.0, sample_time: float = 0.01) -> None:
        self.torque = torque
        self.sample_time = sample_time
        self.stats = ControllerStats()
        self.seen: list[Measurement] = []

    def reset(self, measurement: Measurement) -> None:
        self.seen = []

    def compute(self, measurement: Measurement) -> float:
        self.seen.append(measurement)
        return self.torque


@pytest.fixture(scope="module")
def plant(fmu_path):
    with FMUPlant(fmu_path) as open_plant:
        yield open_plant


@pytest.fixture(scope="module")
def paper_run(plant):
    return run_closed_loop(PaperLMPC(), plant=plant, stop_time=3.0)


def _fmu_step(plant: FMUPlant, x: np.ndarray, u: float, h: float) -> np.ndarray:
    plant.start({}, x, grip=False)
    plant.step(0.0, h, u)
    return plant.read()[0][:6]


def test_one_step_prediction_matches_fmu_to_euler_order(plant) -> None:
    # The LMPC's one-step prediction x_r + c = x + T f(x, u) (at the linearization point) is
    # forward Euler: its error to the FMU's accurate step is O(T^2), so it drops ~4x per halving.
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    u = 5.0
    errors = []
    for T in (0.01, 0.005, 0.0025):
        A, B, c = PaperLMPC(sample_time=T).prediction_model(x, u)
        predicted = A @ x + B[:, 0] * u + c
        errors.append(float(np.linalg.norm(predicted - _fmu_step(plant, x, u, T))))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.5 < r < 4.5 for r in ratios), (errors, ratios)
    assert errors[0] < 0.05  # at T = 10 ms the prediction is off by a few 1e-2 at most


def test_linear_prediction_of_a_perturbed_input_matches_fmu(plant) -> None:
    # Away from u_r, the prediction's input sensitivity B = T f_u: the change of the FMU's step
    # for du is B du up to O(T^2) terms, well inside 5 % of it here.
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    T, du = 0.01, 2.0
    A, B, c = PaperLMPC(sample_time=T).prediction_model(x, 0.0)
    fmu_change = _fmu_step(plant, x, du, T) - _fmu_step(plant, x, 0.0, T)
    omega_change = fmu_change[3:]
    np.testing.assert_allclose(omega_change, B[3:, 0] * du, rtol=0.05)


def test_fmu_directional_derivatives_match_controller_jacobians(fmu_path, paper_run) -> None:
    from fmpy import extract, read_model_description

    from conftest import new_instance

    description = read_model_description(str(fmu_path))
    if not description.modelExchange.providesDirectionalDerivative:
        pytest.skip("the FMU does not provide directional derivatives")
    variables = {v.name: v.valueReference for v in description.modelVariables}
    derivative_vrs = [d.variable.valueReference for d in description.derivatives]
    known_vrs = [variables[n] for n in STATE_NAMES] + [variables["u"]]
    fmu, _log = new_instance(extract(str(fmu_path)), "me", "jacobians")
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.enterContinuousTimeMode()
    params = model.RobotParameters()
    worst = 0.0
    try:
        # Along the paper run: every 20th sample (15 points from rest to fast swinging).
        for k in range(0, paper_run.time.size, 20):
            x = paper_run.state[k]
            u = float(paper_run.u[k])
            fmu.setContinuousStates((ctypes.c_double * 6)(*x), 6)
            fmu.setReal([variables["u"]], [u])
            jac_fmu = np.column_stack(
                [
                    fmu.getDirectionalDerivative(derivative_vrs, known_vrs, list(np.eye(7)[j]))
                    for j in range(7)
                ]
            )
            _, f_x, f_u = model.linearize(x, u, params)
            jac_model = np.hstack([f_x, f_u])
            scale = np.maximum(np.abs(jac_model), 1.0)
            worst = max(worst, float(np.max(np.abs(jac_fmu - jac_model) / scale)))
    finally:
        fmu.terminate()
        fmu.freeInstance()
    # Both are analytic chain rules of the same generated expressions: agreement to round-off.
    assert worst < 1e-9, worst


def test_paper_run_records_every_sample_and_stays_within_torque_bound(paper_run) -> None:
    result = paper_run
    assert result.time.size == 300
    assert result.time[-1] == pytest.approx(2.99)
    assert result.final_time == pytest.approx(3.0)
    np.testing.assert_allclose(result.state[0], model.PAPER_START_STATE, atol=1e-15)
    assert np.all(np.isfinite(result.u))
    assert np.max(np.abs(result.u)) <= 30.0
    assert result.torque_violations == 0
    np.testing.assert_array_equal(result.u_applied, result.u)  # far inside: nothing saturated
    assert result.controller_stats.qp_failures == 0
    # The recorded gripper position is the plant's kinematics of the recorded state.
    gripper = model.gripper_position(result.state[:, :3].T, model.RobotParameters())
    np.testing.assert_allclose(gripper[0], result.x_ee, atol=1e-12)
    np.testing.assert_allclose(gripper[1], result.y_ee, atol=1e-12)


def test_paper_run_outcome_is_as_documented(paper_run) -> None:
    # docs/paper_reproduction.md reports these numbers; a change of the controller or the
    # plant that moves them must update the document.
    distance = np.hypot(paper_run.x_ee - 1.0, paper_run.y_ee)
    k = int(np.argmin(distance))
    assert distance[k] == pytest.approx(0.0612, abs=5e-4)
    assert paper_run.time[k] == pytest.approx(0.88)
    assert np.max(np.abs(paper_run.u)) < 0.05
    assert paper_run.joint_violations > 0  # eq. 23 cannot be enforced with a 20 ms horizon


def test_closed_loop_with_active_bound_never_exceeds_it(plant) -> None:
    # Controller and plant with tau_max = 5 mN m: the paper's torques (~30 mN m) saturate.
    tau = 0.005
    controller = PaperLMPC(model.RobotParameters(tau_max=tau))
    result = run_closed_loop(
        controller, plant=plant, stop_time=1.0, plant_parameters={"tau_max": tau}
    )
    assert np.max(np.abs(result.u)) <= tau
    assert np.max(np.abs(result.u)) == pytest.approx(tau)  # the bound is reached
    assert result.torque_violations == 0
    np.testing.assert_array_equal(result.u_applied, result.u)


def test_master_counts_torque_beyond_plant_bound(plant) -> None:
    result = run_closed_loop(
        ConstantTorque(2.0), plant=plant, stop_time=0.1, plant_parameters={"tau_max": 1.0}
    )
    assert result.torque_violations == result.time.size == 10
    np.testing.assert_allclose(result.u_applied, 1.0)  # the FMU saturates, the master reports


def test_master_rejects_non_finite_torque(plant) -> None:
    with pytest.raises(RuntimeError, match="non-finite"):
        run_closed_loop(ConstantTorque(math.nan), plant=plant, stop_time=0.05)


def test_plant_parameters_reach_the_fmu_not_the_controller(plant) -> None:
    controller = ConstantTorque(0.0)
    heavy = run_closed_loop(controller, plant=plant, stop_time=0.3, plant_parameters={"m2": 2.2})
    nominal = run_closed_loop(ConstantTorque(0.0), plant=plant, stop_time=0.3)
    assert heavy.plant_parameters["m2"] == 2.2
    assert nominal.plant_parameters["m2"] == 2.0
    assert not np.allclose(heavy.state[-1], nominal.state[-1])
    with pytest.raises(ConfigError, match="'bogus'"):
        run_closed_loop(ConstantTorque(), plant=plant, stop_time=0.1, plant_parameters={"bogus": 1})


def test_measurement_noise_is_seeded_and_only_on_angles(plant) -> None:
    controllers = [ConstantTorque() for _ in range(3)]
    runs = [
        run_closed_loop(
            controller, plant=plant, stop_time=0.5, measurement_noise_std=1e-3, seed=seed
        )
        for controller, seed in zip(controllers, (7, 7, 8), strict=True)
    ]
    noise = runs[0].measured_state - runs[0].state
    np.testing.assert_array_equal(noise[:, 3:], 0.0)
    assert 0.7e-3 < np.std(noise[:, :3]) < 1.3e-3
    np.testing.assert_array_equal(runs[0].measured_state, runs[1].measured_state)
    assert not np.array_equal(runs[0].measured_state, runs[2].measured_state)
    # What the controller received is the noisy measurement.
    seen = np.array([m.state for m in controllers[0].seen])
    np.testing.assert_array_equal(seen, runs[0].measured_state)


def test_rows_hold_the_state_at_time_and_the_torque_after_it(plant, paper_run) -> None:
    # Row k: the state at time[k] and the torque held on [time[k], time[k] + T). Stepping the
    # FMU from row k's state with row k's torque must give row k + 1's state, to the FMU
    # integrator's tolerance (default 1e-10; a restart changes its internal step sequence,
    # observed differences ~1e-12).
    for k in (0, 50, 120, 250):
        x_next = _fmu_step(plant, paper_run.state[k], float(paper_run.u[k]), 0.01)
        np.testing.assert_allclose(x_next, paper_run.state[k + 1], atol=1e-9)


def test_grasp_is_recorded_located_and_stops_the_run(plant) -> None:
    # The unactuated swing from the paper's pose comes back up through the line near x = 0.94 m
    # after ~0.9 s (see docs/paper_reproduction.md): with grip on, it grasps there.
    result = run_closed_loop(
        ConstantTorque(0.0), plant=plant, stop_time=3.0, grip=True, stop_on_grasps=1
    )
    assert result.stopped_on_grasps
    assert len(result.grasps) == 1
    grasp = result.grasps[0]
    assert grasp.located
    assert result.time[-1] < grasp.time_s <= result.final_time
    assert 0.5 < grasp.pivot_x_m < 1.0
    assert grasp.target_distance_m == pytest.approx(abs(grasp.pivot_x_m - 1.0), abs=2e-3)
    assert grasp.gripper_speed_m_s > 0.1
    assert grasp.impact_loss_J > 0
    assert grasp.energy_input_J == 0.0  # no torque, no motor energy
    assert result.grasp_count[-1] == 0  # the last row is the sample before the grasp


def test_grip_false_never_grasps(paper_run) -> None:
    assert paper_run.grasps == []
    assert np.all(paper_run.grasp_count == 0)


def test_stop_on_failure_ends_the_run_at_the_first_failed_grasp():
    from brachiation_cosim.config import resolve_config
    from brachiation_cosim.run import execute

    # A 10 % heavier holding arm makes the tuned preset's first grasp miss (far off target).
    config = resolve_config(
        {"plant": {"m1": 1.1}, "cycles": 3, "stop_time": 9.0, "stop_on_failure": True},
        preset="tuned",
    )
    result, metrics = execute(config)
    assert len(metrics["grasps"]) == 1 and not metrics["grasps"][0]["success"]
    assert metrics["stopped_on_failed_grasp"] and not metrics["success"]
    assert result.final_time < 3.0


class _HistoryEnforcingFMU:
    """Wraps the plant's fmpy slave and fails as an FMU that honours
    ``noSetFMUStatePriorToCurrentPoint`` would: after a doStep that promised no return, a
    state saved before it can no longer be set."""

    def __init__(self, slave) -> None:
        self._slave = slave
        self._step = slave.fmi2DoStep
        self._steps = 0
        self._saved_at: dict[int, int] = {}
        self.promised_at: list[int] = []  # step counts of the doSteps with the flag true
        self.flags: list[int] = []

    def __getattr__(self, name):
        return getattr(self._slave, name)

    def fmi2DoStep(self, component, t, h, no_set_prior):  # noqa: N802 - the FMI name
        self._steps += 1
        self.flags.append(int(no_set_prior))
        if no_set_prior:
            self.promised_at.append(self._steps)
        return self._step(component, t, h, no_set_prior)

    def getFMUState(self):  # noqa: N802
        state = self._slave.getFMUState()
        self._saved_at[id(state)] = self._steps
        return state

    def setFMUState(self, state):  # noqa: N802
        saved = self._saved_at[id(state)]
        if any(step > saved for step in self.promised_at):
            raise AssertionError("setFMUState to a state before a doStep that promised not to")
        return self._slave.setFMUState(state)


def test_the_master_keeps_its_promise_about_earlier_states(fmu_path) -> None:
    # The grasp locator sets states saved before a step: those steps must say so.
    with FMUPlant(fmu_path) as open_plant:
        spy = _HistoryEnforcingFMU(open_plant._fmu)
        open_plant._fmu = spy
        result = run_closed_loop(
            ConstantTorque(0.0), plant=open_plant, stop_time=3.0, grip=True, stop_on_grasps=1
        )
    assert result.grasps and result.grasps[0].located
    assert 0 in spy.flags  # the steps that keep a state to return to say so
