"""The ``tuned`` controller: configuration, single transfer against the nonlinear model (scipy)
and against the FMU through the master, robustness cases, bounds and the QP fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from brachiation_cosim import config, cosim, model
from brachiation_cosim.controllers import tuned
from brachiation_cosim.controllers.base import Measurement
from brachiation_cosim.controllers.discrete_model import rk4_step, rk4_step_with_jacobians
from brachiation_cosim.controllers.lmpc_core import LTVMPCSolution
from brachiation_cosim.controllers.swing_planner import SwingPlan
from brachiation_cosim.controllers.tuned import (
    BENT_REPLAN_ACCEPT_DEFECT,
    REPLAN_ACCEPT_DEFECT,
    TunedController,
    TunedSettings,
)
from brachiation_cosim.errors import ConfigError

PARAMS = model.RobotParameters()
TARGET_DX = 2 * PARAMS.l
#: Success criteria of a brachiation run.
DISTANCE_M = 0.01
SPEED_M_S = 0.1
#: The FMU's default capture tolerance (m): the gripper closes when y_ee rises through -tol.
CAPTURE_TOLERANCE_M = 1e-3


@pytest.fixture(scope="module")
def controller_factory():
    """Controllers share the (cached) plan; each test gets a fresh controller state."""

    def make(**changes) -> TunedController:
        return TunedController(PARAMS, TunedSettings(**changes), target_dx=TARGET_DX)

    return make


def test_bad_settings_name_the_key() -> None:
    for key, value in (("horizon", 1), ("terminal_speed", 0.2), ("r_torque", 0.0),
                       ("swing_duration", 5.0), ("replan_iterations", -1),
                       ("prediction", "euler")):
        with pytest.raises(ConfigError, match=key):
            TunedSettings(**{key: value}).validate()


def test_tuned_preset_builds_the_controller() -> None:
    run = config.resolve_config(preset="tuned")
    assert run.controller == "tuned"
    assert run.grip_enabled
    controller = run.build_controller()
    assert isinstance(controller, TunedController)
    assert controller.target_dx == pytest.approx(run.target_distance)


def _simulate_with_scipy(controller: TunedController, stop_time: float = 1.6):
    """Closed loop against the nonlinear model (DOP853), zero-order hold, with the FMU's
    capture event (gripper height rising through -capture tolerance) located by scipy."""
    x = model.PAPER_START_STATE.copy()
    T = controller.sample_time
    torques = []
    controller.reset(Measurement(time=0.0, state=x.copy()))

    def capture(_t, y, _u=0.0):
        return model.gripper_position(y[:3], PARAMS)[1] + CAPTURE_TOLERANCE_M

    capture.terminal = True
    capture.direction = 1.0
    for k in range(int(round(stop_time / T))):
        t = k * T
        u = controller.compute(Measurement(time=t, state=x.copy()))
        torques.append(u)
        sol = solve_ivp(
            lambda _t, y, u=u: model.state_derivative(y, u, PARAMS), (t, t + T), x,
            method="DOP853", rtol=1e-10, atol=1e-10, events=capture, args=(),
        )
        if sol.status == 1:
            return sol.t_events[0][0], sol.y_events[0][0], np.array(torques)
        x = sol.y[:, -1]
    return None, x, np.array(torques)


def test_single_transfer_against_the_nonlinear_model(controller_factory) -> None:
    controller = controller_factory()
    t_grasp, x_grasp, torques = _simulate_with_scipy(controller)
    assert t_grasp is not None, "the gripper never came back to the line"
    assert t_grasp <= 3.0
    gripper = model.gripper_position(x_grasp[:3], PARAMS)
    assert math.hypot(gripper[0] - TARGET_DX, gripper[1]) <= DISTANCE_M
    assert np.linalg.norm(model.gripper_velocity(x_grasp, PARAMS)) <= SPEED_M_S
    assert np.max(np.abs(torques)) <= PARAMS.tau_max
    assert controller.stats.qp_failures == 0


def _transfer(fmu_path, controller, target_dx=TARGET_DX, **kwargs) -> cosim.CosimResult:
    return cosim.run_closed_loop(
        controller, fmu_path=fmu_path, stop_time=2.0, grip=True, target_dx=target_dx,
        stop_on_grasps=1, **kwargs,
    )


def _assert_transfers_succeeded(
    result: cosim.CosimResult, cycles: int = 1, spacing: float = TARGET_DX
) -> None:
    """Every grasp meets the issue's criteria, each one spacing ahead of the previous."""
    assert len(result.grasps) == cycles
    release = 0.0
    for grasp in result.grasps:
        assert grasp.located
        assert grasp.time_s - release <= 3.0
        assert grasp.target_distance_m <= DISTANCE_M
        assert grasp.gripper_speed_m_s <= SPEED_M_S
        release = grasp.time_s
    pivots = np.array([0.0] + [grasp.pivot_x_m for grasp in result.grasps])
    np.testing.assert_allclose(np.diff(pivots), spacing, atol=DISTANCE_M)
    assert np.max(np.abs(result.u)) <= PARAMS.tau_max
    assert result.torque_violations == 0
    assert result.joint_violations == 0


def test_rk4_prediction_model_is_the_planners_step_linearised() -> None:
    rng = np.random.default_rng(3)
    x_bar = np.concatenate([rng.uniform(-3.0, 3.0, (3, 30)), rng.uniform(-6.0, 6.0, (3, 30))])
    u_bar = rng.uniform(-20.0, 20.0, 30)
    a, b, c = tuned.rk4_prediction_model(x_bar, u_bar, PARAMS, 0.01)
    x_next, a_rk4, b_rk4 = rk4_step_with_jacobians(x_bar, u_bar, 0.01, PARAMS)
    np.testing.assert_array_equal(a, a_rk4)
    np.testing.assert_array_equal(b, b_rk4)
    # exact at the linearisation points: a x_bar + b u_bar + c = RK4(x_bar, u_bar)
    affine = (a @ x_bar.T[..., None])[..., 0] + b[..., 0] * u_bar[:, None] + c
    np.testing.assert_allclose(affine, x_next.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x_next[:, 4], rk4_step(x_bar[:, 4], u_bar[4], 0.01, PARAMS),
                               rtol=0, atol=1e-12)


def test_single_transfer_through_the_fmu(fmu_path, controller_factory) -> None:
    controller = controller_factory()
    assert controller._prediction_model is tuned.prediction_model  # stretched: taylor2
    result = _transfer(fmu_path, controller)
    _assert_transfers_succeeded(result)
    assert controller.stats.qp_failures == 0


@pytest.mark.parametrize("ratio", [1.6, 1.9], ids=["1.6l", "1.9l"])
def test_single_transfer_between_rungs_closer_than_2l(fmu_path, ratio: float) -> None:
    """A bent grasp pose (1.6 l, and 1.9 l, nearly stretched): the swing from the two-rung
    start, found by continuation in the terminal condition, tracked through the FMU to a
    grasp that meets the criteria. Budget: ~8 s each (planning ~6 s)."""
    spacing = ratio * PARAMS.l
    start = model.rungs_start_state(spacing, PARAMS)
    controller = TunedController(PARAMS, TunedSettings(), target_dx=spacing, start_state=start)
    assert controller.bent
    assert controller._prediction_model is tuned.rk4_prediction_model  # prediction = "auto"
    assert controller.swings[0].plan.converged
    result = _transfer(fmu_path, controller, target_dx=spacing, start_state=start)
    _assert_transfers_succeeded(result, spacing=spacing)


@pytest.mark.parametrize(
    ("plant", "noise"),
    [({"fv1": 0.03, "fv2": 0.03, "fv3": 0.03}, 0.0), ({"m2": 1.8}, 0.0)],
    ids=["friction x3", "m2 x0.9"],
)
def test_robustness_cases_that_pass(fmu_path, controller_factory, plant, noise) -> None:
    """Two rows of docs/robustness.md (the controller keeps its nominal model)."""
    result = _transfer(
        fmu_path, controller_factory(), plant_parameters=plant, measurement_noise_std=noise,
        seed=0,
    )
    _assert_transfers_succeeded(result)


def test_qp_failure_takes_the_lqr_fallback_within_bounds(controller_factory) -> None:
    controller = controller_factory()
    controller.reset(Measurement(time=0.0, state=model.PAPER_START_STATE.copy()))

    def failing_solve(*_args, **_kwargs) -> LTVMPCSolution:
        n = controller.settings.horizon
        return LTVMPCSolution(
            u=np.full((n, 1), np.nan), x=np.full((n + 1, 6), np.nan),
            y=np.full((n, 10), np.nan), solved=False, status="PROXQP_MAX_ITER_REACHED",
            iterations=0, objective=np.nan, relaxed_state_bounds=0,
            multipliers=np.zeros(0),
        )

    controller._mpc.solve = failing_solve  # force the failure path
    far_off = model.PAPER_START_STATE + np.array([0.5, -1.0, 0.8, 5.0, -9.0, 7.0])
    for k, state in enumerate((model.PAPER_START_STATE, far_off)):
        u = controller.compute(Measurement(time=0.01 * k, state=state))
        assert math.isfinite(u) and abs(u) <= PARAMS.tau_max
    assert controller.stats.qp_failures == 2 and controller.stats.fallbacks == 2


@pytest.mark.parametrize(
    ("spacing", "plant"),
    [
        (TARGET_DX, {}),
        (1.6 * PARAMS.l, {}),
        (1.9 * PARAMS.l, {}),
        (1.95 * PARAMS.l, {}),
        (1.98 * PARAMS.l, {}),
    ],
    ids=["2l nominal", "1.6l nominal", "1.9l nominal", "1.95l nominal", "1.98l nominal"],
)
def test_five_transfers_through_the_fmu(fmu_path, spacing, plant) -> None:
    """Five consecutive transfers (``--cycles 5``), each swing re-planned from the measured
    post-grasp state and tracked. At 2 l the later swings are found offline by continuation
    in the start state until the gait is periodic. Bent grasp poses (from the two-rung
    start): every swing is planned afresh by terminal continuation from the sampled
    post-grasp state of the one before (at 1.98 l swings are walked over from closer
    spacings, ``gait._bent_swing_from_closer_spacing``, and the gait is found only
    with the end margin raised, ``tuned.BENT_MARGIN_FALLBACK``) and tracked with the RK4
    prediction model. Budget: ~5-12 s each (offline planning 4-10 s). The five-cycle rows of
    docs/robustness.md with a model error are not tests: those runs are chaotic (changes of
    the solvers at the level of their tolerances have lost and regained them, see there)."""
    cycles = 5
    bent = spacing < TARGET_DX
    start = model.rungs_start_state(spacing, PARAMS)
    controller = TunedController(
        PARAMS, TunedSettings(), target_dx=spacing, start_state=start, cycles=cycles
    )
    assert controller.bent == bent
    assert len(controller.swings) >= 2
    assert all(swing.plan.converged for swing in controller.swings)
    result = cosim.run_closed_loop(
        controller, fmu_path=fmu_path, stop_time=1.3 * cycles + 0.7, grip=True,
        target_dx=spacing, stop_on_grasps=cycles, plant_parameters=plant, start_state=start,
    )
    _assert_transfers_succeeded(result, cycles, spacing)
    # every grasp but the last (the run stops there) was re-planned from its measured state
    # by the quick warm-started re-plan, whose result was accepted
    accept = BENT_REPLAN_ACCEPT_DEFECT if bent else REPLAN_ACCEPT_DEFECT
    assert len(controller.replans) == cycles - 1
    assert all(plan.max_defect < accept for plan in controller.replans)


def test_a_torque_one_sample_late_is_planned_for(fmu_path) -> None:
    # Each sample plans from the state the pending torque leads to, one stage further
    # along the swing. Without that the 2 l grasp crossed at 0.41 m/s (measured). The bent
    # gaits grasp too (1.8 l at 0.094 m/s, measured), but with the thin margin of every
    # bent tuned grasp, so only 2 l is a test.
    spacing, cycles = TARGET_DX, 5
    start = model.rungs_start_state(spacing, PARAMS)
    controller = TunedController(
        PARAMS, TunedSettings(), target_dx=spacing, start_state=start, cycles=cycles,
        actuation_delay="one-sample",
    )
    result = cosim.run_closed_loop(
        controller, fmu_path=fmu_path, stop_time=1.3 * cycles + 0.7, grip=True,
        target_dx=spacing, stop_on_grasps=cycles, start_state=start,
        actuation_delay="one-sample",
    )
    _assert_transfers_succeeded(result, cycles, spacing)
    np.testing.assert_array_equal(result.u[1:], result.u_command[:-1])
    # The margin: every grasp at most 0.085 m/s (measured 0.068-0.080 m/s).
    assert max(g.gripper_speed_m_s for g in result.grasps) <= 0.085


def test_planning_summary_reports_the_offline_swings(controller_factory) -> None:
    """metrics.json's ``planning`` entry: every offline swing with its residual."""
    summary = controller_factory().planning_summary()
    assert len(summary["offline_swings"]) == 1
    swing = summary["offline_swings"][0]
    assert swing["converged"] is True and swing["terminal_residual"] < 1e-4
    assert swing["iterations"] > 0 and summary["replans"] == []


def test_a_bent_gait_not_found_is_planned_again_with_a_higher_end(monkeypatch) -> None:
    """``tuned._gait``: the retry with ``bent_end_margin + BENT_MARGIN_FALLBACK[0]`` is kept
    when it finds more swings (the planner is replaced by a stub that finds the whole gait
    only with the raised margin; the LQRs are then computed for real)."""
    calls = []
    seed = tuned.swing_problem(TunedSettings(), 0.9, tuple(model.rungs_start_state(0.9, PARAMS)),
                               bent=True)

    def planner(problem, params, cycles, later_end_height, capture_tolerance):
        calls.append(problem.terminal_height)
        raised = len(calls) > 1
        plans = []
        for k in range(cycles):
            states = np.tile(np.asarray(seed.start_state)[:, None], (1, 101))
            plans.append(SwingPlan(
                times=0.01 * np.arange(101), states=states, torques=np.zeros(100),
                converged=raised or k == 0, iterations=1, max_defect=0.0, effort=0.0,
                solve_time_s=0.0, problem=problem,
            ))
        return plans

    monkeypatch.setattr(tuned, "plan_cycles", planner)
    tuned._gait.cache_clear()
    settings = TunedSettings()
    swings = tuned._gait(PARAMS, settings, 0.9, seed.start_state, 3)
    tuned._gait.cache_clear()
    assert len(calls) == 2
    assert calls[1] == pytest.approx(calls[0] + tuned.BENT_MARGIN_FALLBACK[0])
    assert all(swing.plan.converged for swing in swings)
