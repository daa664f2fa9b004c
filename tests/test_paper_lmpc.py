"""The generic LTV-MPC QP (lmpc_core) and the paper's LMPC controller.

FMU-based checks (one-step prediction vs doStep, directional derivatives, closed loop) are
in test_cosim.py; here the QP is checked against hand solutions and an independent solver,
and the controller against the Python model.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from brachiation_cosim import model
from brachiation_cosim.controllers.base import Measurement
from brachiation_cosim.controllers.lmpc_core import LinearTimeVaryingMPC, input_blocking_matrix
from brachiation_cosim.controllers.paper_lmpc import PaperLMPC

# Tolerances: ProxSuite solves to eps_abs = 1e-9, so solutions agree with exact ones to ~1e-7
# after the conditioning of these small problems; the KKT residuals to ~1e-8.
SOLUTION_TOL = 1e-6
KKT_TOL = 1e-7


def _scalar_problem(horizon: int, u_max: float, x_max: float = np.inf):
    """x_{k+1} = a x + b u + c, y = x, target r: small enough to solve by hand."""
    qp = LinearTimeVaryingMPC(
        n_state=1,
        n_input=1,
        n_output=1,
        horizon=horizon,
        u_min=-u_max,
        u_max=u_max,
        x_min=-x_max,
        x_max=x_max,
    )
    data = dict(A=[[0.9]], B=[[0.5]], c=[0.1], C=[[1.0]], d=[0.0], r=[2.0], Q=[[3.0]], R=[[0.2]])
    return qp, data


def test_one_step_unconstrained_matches_closed_form() -> None:
    # N = 1: min Q (a x0 + b u + c - r)^2 + R u^2  ->  u = Q b (r - a x0 - c) / (Q b^2 + R).
    qp, data = _scalar_problem(horizon=1, u_max=100.0)
    x0 = 0.5
    solution = qp.solve([x0], **data)
    a, b, c, r, q, rr = 0.9, 0.5, 0.1, 2.0, 3.0, 0.2
    expected = q * b * (r - a * x0 - c) / (q * b**2 + rr)
    assert solution.solved
    assert solution.u[0, 0] == pytest.approx(expected, abs=SOLUTION_TOL)
    assert solution.x[1, 0] == pytest.approx(a * x0 + b * expected + c, abs=SOLUTION_TOL)
    cost = q * (solution.x[1, 0] - r) ** 2 + rr * expected**2
    assert solution.objective == pytest.approx(cost, abs=1e-6)


def test_one_step_bound_active_is_the_clipped_optimum() -> None:
    # One variable, convex: the bounded optimum is the unconstrained one clipped (= 1.3 > 1).
    qp, data = _scalar_problem(horizon=1, u_max=1.0)
    solution = qp.solve([0.5], **data)
    assert solution.solved
    assert solution.u[0, 0] == pytest.approx(1.0, abs=SOLUTION_TOL)
    assert solution.multipliers[0] > 0  # upper bound active


def _brute_force(data: dict, x0: float, horizon: int, u_max: float, x_max: float) -> np.ndarray:
    """Independent solution: enumerate active sets of the raw (uncondensed) problem.

    The cost is built by simulating the model forward (not from the condensed matrices), as an
    exact quadratic in U (evaluated at the unit vectors); each subset of at most N active
    constraints gives an equality-constrained QP; the feasible candidate of least cost wins.
    """
    a, b, c = data["A"][0][0], data["B"][0][0], data["c"][0]
    r, q, rr = data["r"][0], data["Q"][0][0], data["R"][0][0]

    def states(u):
        xs, x = [], x0
        for uk in u:
            x = a * x + b * uk + c
            xs.append(x)
        return np.array(xs)

    def cost(u):
        return float(q * np.sum((states(u) - r) ** 2) + rr * np.sum(np.asarray(u) ** 2))

    n = horizon
    eye = np.eye(n)
    c0 = cost(np.zeros(n))
    grad = np.array([(cost(eye[i]) - cost(-eye[i])) / 2 for i in range(n)])
    hess = np.array(
        [
            [cost(eye[i] + eye[j]) - cost(eye[i]) - cost(eye[j]) + c0 for j in range(n)]
            for i in range(n)
        ]
    )
    # rows G u <= h: u <= u_max, -u <= u_max, x_k <= x_max, -x_k <= x_max
    x_free = states(np.zeros(n))
    gain = np.array([states(eye[i]) - x_free for i in range(n)]).T  # d x_k / d u_i
    G = np.vstack([eye, -eye, gain, -gain])
    h = np.concatenate([np.full(n, u_max), np.full(n, u_max), x_max - x_free, x_max + x_free])
    finite = np.isfinite(h)
    G, h = G[finite], h[finite]
    best, best_cost = None, np.inf
    for size in range(n + 1):
        for active in itertools.combinations(range(G.shape[0]), size):
            rows = list(active)
            kkt = np.block([[hess, G[rows].T], [G[rows], np.zeros((size, size))]])
            rhs = np.concatenate([-grad, h[rows]])
            try:
                sol = np.linalg.solve(kkt, rhs)
            except np.linalg.LinAlgError:
                continue
            u = sol[:n]
            if np.all(G @ u <= h + 1e-9) and cost(u) < best_cost:
                best, best_cost = u, cost(u)
    assert best is not None
    return best


@pytest.mark.parametrize("x_max", [np.inf, 1.2])
def test_two_step_qp_matches_active_set_enumeration_and_kkt(x_max: float) -> None:
    u_max = 0.8
    qp, data = _scalar_problem(horizon=2, u_max=u_max, x_max=x_max)
    x0 = 0.5
    solution = qp.solve([x0], **data)
    assert solution.solved
    reference = _brute_force(data, x0, 2, u_max, x_max)
    np.testing.assert_allclose(solution.u[:, 0], reference, atol=SOLUTION_TOL)
    # KKT of the condensed QP: H v + g + C^T z = 0; l <= C v <= u; z_i > 0 only at u_i,
    # z_i < 0 only at l_i.
    problem = qp.last_problem
    v = solution.u[:, 0]
    z = solution.multipliers
    np.testing.assert_allclose(problem.H @ v + problem.g + problem.C.T @ z, 0.0, atol=KKT_TOL)
    cv = problem.C @ v
    assert np.all(cv <= problem.u + KKT_TOL) and np.all(cv >= problem.l - KKT_TOL)
    for i, zi in enumerate(z):
        if zi > KKT_TOL:
            assert cv[i] == pytest.approx(problem.u[i], abs=1e-6)
        elif zi < -KKT_TOL:
            assert cv[i] == pytest.approx(problem.l[i], abs=1e-6)
    # The state bound of the second case is active: the check can see it.
    if np.isfinite(x_max):
        assert np.max(solution.x[1:, 0]) == pytest.approx(x_max, abs=1e-6)


def _double_integrator_with_a_small_output(horizon: int) -> LinearTimeVaryingMPC:
    """Position and velocity, one input; output 1 is the position at 1e-4 scale (bounded)."""
    return LinearTimeVaryingMPC(2, 1, 2, horizon, u_min=-2.0, u_max=2.0, bounded_outputs=(1,))


def _small_output_sample(mpc: LinearTimeVaryingMPC, x0, rows_on: bool, bound: float):
    sample_time, scale = 0.05, 1e-4
    n = mpc.horizon
    return mpc.solve(
        x0,
        A=[[1.0, sample_time], [0.0, 1.0]],
        B=[[0.5 * sample_time**2], [sample_time]],
        c=[0.0, 0.0],
        C=[[1.0, 0.0], [scale if rows_on else 0.0, 0.0]],
        d=[0.0, 0.0],
        r=np.tile([1.0, 0.0], (n, 1)),
        Q=np.diag([10.0, 0.0]),
        R=[[0.01]],
        y_max=np.full((n, 1), bound * scale if rows_on else np.inf),
    )


def test_bound_rows_are_scaled_to_unit_norm() -> None:
    mpc = _double_integrator_with_a_small_output(horizon=10)
    solution = _small_output_sample(mpc, [0.0, 0.0], rows_on=True, bound=0.6)
    assert solution.solved
    problem = mpc.last_problem
    norms = np.linalg.norm(problem.C[mpc.n_var :], axis=1)
    # Every stage's position depends on the inputs (stage 1's through 0.5 T^2 u_0).
    np.testing.assert_allclose(norms, 1.0, rtol=1e-12)
    # The scaled bound is the same constraint: the predicted output respects it.
    assert np.max(solution.y[:, 1]) <= 0.6e-4 * (1 + 1e-6)


def test_rows_that_appear_later_get_a_new_preconditioner() -> None:
    # Output rows zero at the first solves (as the tuned controller's gripper rows away from
    # the grasp), then filled with an active bound: with the preconditioner of the first QP
    # and rows at 1e-4 scale, ProxSuite failed every solve after the rows appeared (measured
    # before the rows were scaled and the preconditioner refreshed).
    mpc = _double_integrator_with_a_small_output(horizon=20)
    x = np.zeros(2)
    flags = []
    for k in range(10):
        rows_on = k >= 4
        solution = _small_output_sample(mpc, x, rows_on=rows_on, bound=0.6)
        assert solution.solved, (k, solution.status)
        if rows_on:
            assert np.max(solution.y[:, 1]) <= 0.6e-4 * (1 + 1e-6)
        flags.append(solution.preconditioned)
        x = solution.x[1]
    assert flags == [True, False, False, False, True, False, False, False, False, False]


def test_control_horizon_blocks_inputs() -> None:
    assert np.array_equal(input_blocking_matrix(3, 1, 1), np.ones((3, 1)))
    qp = LinearTimeVaryingMPC(1, 1, 1, horizon=3, u_min=-5, u_max=5, control_horizon=1)
    solution = qp.solve([0.0], [[1.0]], [[1.0]], [0.0], [[1.0]], [0.0], [3.0], [[1.0]], [[0.01]])
    assert solution.solved
    assert np.ptp(solution.u) == 0.0


def test_unreachable_state_bound_is_lifted_not_infeasible() -> None:
    # x_1 = 2 x_0 + 0.01 u, x_0 = 1, |u| <= 1, bound x <= 1: no input can meet it.
    qp = LinearTimeVaryingMPC(1, 1, 1, horizon=1, u_min=-1, u_max=1, x_min=-1, x_max=1)
    solution = qp.solve([1.0], [[2.0]], [[0.01]], [0.0], [[1.0]], [0.0], [0.0], [[1.0]], [[1.0]])
    assert solution.solved
    assert solution.relaxed_state_bounds == 1
    assert abs(solution.u[0, 0]) <= 1 + 1e-9


def test_output_bounds_hold_per_stage_and_unreachable_ones_are_lifted() -> None:
    # x' = x + u, outputs y = (x, 2 x); the reference pulls x to 3 (|u| <= 1). y[1] <= 2 at
    # stage 2 only caps x_2 at 1 there, stage 3 is free again; a bound no input reaches is
    # lifted and counted.
    qp = LinearTimeVaryingMPC(1, 1, 2, horizon=3, u_min=-1, u_max=1, bounded_outputs=(1,))
    C = [[1.0], [2.0]]
    args = ([0.0], [[1.0]], [[1.0]], [0.0], C, [0.0, 0.0], [3.0, 6.0], np.eye(2), [[1e-3]])
    free = qp.solve(*args)
    bounded = qp.solve(*args, y_max=[[np.inf], [2.0], [np.inf]])
    assert free.solved and bounded.solved
    assert free.x[2, 0] == pytest.approx(2.0, abs=1e-6)  # unbounded: full input twice
    assert bounded.y[1, 1] <= 2.0 + 1e-7 and bounded.y[1, 1] == pytest.approx(2.0, abs=1e-6)
    assert bounded.relaxed_state_bounds == 0
    unreachable = qp.solve(*args, y_max=[[-5.0], [np.inf], [np.inf]])
    assert unreachable.solved and unreachable.relaxed_state_bounds == 1
    with pytest.raises(ValueError, match="bounded_outputs"):
        LinearTimeVaryingMPC(1, 1, 2, horizon=1, u_min=-1, u_max=1, bounded_outputs=(2,))


def test_jointly_infeasible_bounds_are_reported_after_a_cold_retry() -> None:
    # x1' = u, x2' = -u with x1, x2 >= 0.5 and |u| <= 1: each row alone is reachable (so none
    # is lifted), together they are not. The warm solve fails, the cold retry detects it.
    qp = LinearTimeVaryingMPC(2, 1, 1, horizon=1, u_min=-1, u_max=1, x_min=0.5, x_max=np.inf)
    A = np.zeros((2, 2))
    B = np.array([[1.0], [-1.0]])
    solution = qp.solve([0.0, 0.0], A, B, [0.0, 0.0], [[1.0, 0.0]], [0.0], [0.0], [[1.0]], [[1.0]])
    assert solution.relaxed_state_bounds == 0
    assert not solution.solved
    assert solution.cold_retry
    assert solution.status in ("PROXQP_PRIMAL_INFEASIBLE", "PROXQP_MAX_ITER_REACHED")
    assert np.all(np.isnan(solution.u))
    # The next, feasible problem is solved again (the solver is usable after the retry).
    feasible = qp.solve([0.0, 0.0], A, B, [1.0, 1.0], [[1.0, 0.0]], [0.0], [0.0], [[1.0]], [[1.0]])
    assert feasible.solved


def test_max_iter_one_reports_failure() -> None:
    qp, data = _scalar_problem(horizon=2, u_max=0.8, x_max=1.2)
    qp.settings.max_iter = 1
    solution = qp.solve([0.5], **data)
    assert not solution.solved
    assert solution.status != "PROXQP_SOLVED"
    assert np.all(np.isnan(solution.u))


# --- the paper's controller --------------------------------------------------------------


def _meas(x, t=0.0) -> Measurement:
    return Measurement(time=t, state=np.asarray(x, dtype=float))


def test_prediction_model_is_the_euler_step_of_the_linearization() -> None:
    params = model.RobotParameters()
    controller = PaperLMPC(params)
    x_r = np.array([-2.5, 0.4, -0.3, 1.0, -2.0, 0.5])
    u_r = 3.0
    A, B, c = controller.prediction_model(x_r, u_r)
    T = controller.sample_time
    # At the linearization point the prediction is exactly x_r + T f(x_r, u_r) ...
    f = model.state_derivative(x_r, u_r, params)
    np.testing.assert_allclose(A @ x_r + B[:, 0] * u_r + c, x_r + T * f, atol=1e-12)
    # ... and its input sensitivity is T f_u: compare with a central difference of f.
    h = 1e-4
    fd = (
        model.state_derivative(x_r, u_r + h, params) - model.state_derivative(x_r, u_r - h, params)
    ) / (2 * h)
    np.testing.assert_allclose(B[:, 0], T * fd, rtol=1e-6, atol=1e-10)


def _step_true(x, u, T, params):
    sol = solve_ivp(
        lambda t, y: model.state_derivative(y, u, params),
        (0.0, T),
        x,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    return sol.y[:, -1]


def test_one_step_prediction_error_is_second_order_in_T_model() -> None:
    # Same check as against the FMU in test_cosim.py, here against an accurate integration of
    # the Python model: the Euler prediction error halves twice (~T^2) when T halves.
    params = model.RobotParameters()
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    u = 5.0
    errors = []
    for T in (0.01, 0.005, 0.0025):
        controller = PaperLMPC(params, sample_time=T)
        A, B, c = controller.prediction_model(x, u)
        predicted = A @ x + B[:, 0] * u + c
        errors.append(np.linalg.norm(predicted - _step_true(x, u, T, params)))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.5 < r < 4.5 for r in ratios), (errors, ratios)


def test_controller_respects_torque_bound_when_active() -> None:
    # A tiny tau_max so that the bound is active in this short closed loop (paper Q, R).
    params = model.RobotParameters(tau_max=0.005)
    controller = PaperLMPC(params)
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    controller.reset(_meas(x))
    torques = []
    for k in range(30):
        u = controller.compute(_meas(x, 0.01 * k))
        torques.append(u)
        x = _step_true(x, u, 0.01, params)
    torques = np.array(torques)
    assert np.all(np.isfinite(torques))
    assert np.max(np.abs(torques)) <= 0.005
    assert np.max(np.abs(torques)) == pytest.approx(0.005)  # the bound is actually reached
    assert controller.stats.qp_failures == 0


def test_forced_qp_failure_takes_the_fallback_and_is_counted() -> None:
    params = model.RobotParameters()
    controller = PaperLMPC(params)
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    controller.reset(_meas(x))
    first = controller.compute(_meas(x))
    planned_next = controller.last_solution.u[1, 0]
    assert controller.stats.qp_failures == 0
    controller.qp.settings.max_iter = 1  # ProxSuite cannot converge in one iteration
    second = controller.compute(_meas(x, 0.01))
    assert not controller.last_solution.solved
    assert controller.stats.qp_failures == 1
    assert controller.stats.fallbacks == 1
    # Fallback: the previous plan's second input, within the bound.
    assert second == pytest.approx(float(np.clip(planned_next, -30, 30)))
    assert math.isfinite(first)
    third = controller.compute(_meas(x, 0.02))
    assert math.isfinite(third) and abs(third) <= params.tau_max
    assert controller.stats.qp_failures == 2


def test_forced_status_failure_with_monkeypatch(monkeypatch: pytest.MonkeyPatch) -> None:
    # Whatever the solver returns when it reports failure (here: NaN), the torque stays finite.
    controller = PaperLMPC(model.RobotParameters())
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    controller.reset(_meas(x))
    original = controller.qp.solve

    def broken(*args, **kwargs):
        solution = original(*args, **kwargs)
        return type(solution)(
            **{
                **solution.__dict__,
                "solved": False,
                "status": "PROXQP_PRIMAL_INFEASIBLE",
                "u": np.full_like(solution.u, np.nan),
            }
        )

    monkeypatch.setattr(controller.qp, "solve", broken)
    u = controller.compute(_meas(x))
    assert u == 0.0  # no previous plan, previous torque 0: hold it
    assert controller.stats.qp_failures == 1


def test_paper_controller_on_the_python_model_barely_acts() -> None:
    # The paper's formulation with the project's defaults: a 20 ms horizon sees only the
    # T^2-scaled effect of u on the gripper, so R = 1 keeps the torque tiny (documented in
    # docs/paper_reproduction.md; the FMU run is in test_cosim.py).
    params = model.RobotParameters()
    controller = PaperLMPC(params)
    x = model.PAPER_START_STATE.copy()
    controller.reset(_meas(x))
    torques = []
    for k in range(50):
        u = controller.compute(_meas(x, 0.01 * k))
        torques.append(u)
        x = _step_true(x, u, 0.01, params)
    assert np.max(np.abs(torques)) < 0.1
    assert controller.stats.qp_failures == 0


def test_after_a_grasp_the_controller_model_swaps_the_arm_masses() -> None:
    # Arm 3 holding (support_arm = 3): the FMU relabels with m1 <-> m3, so must the controller.
    params = model.RobotParameters(m1=1.0, m3=1.5)
    controller = PaperLMPC(params)
    x = np.array([-2.0, 0.5, 0.3, 1.5, -1.0, 2.0])
    A3, B3, _ = controller.prediction_model(x, 0.0, support_arm=3)
    swapped = params.with_values(m1=1.5, m3=1.0)
    _, f_x, f_u = model.linearize(x, 0.0, swapped)
    np.testing.assert_allclose(A3, np.eye(6) + 0.01 * f_x, atol=1e-14)
    np.testing.assert_allclose(B3, 0.01 * f_u, atol=1e-14)
    A1, _, _ = controller.prediction_model(x, 0.0, support_arm=1)
    assert not np.allclose(A1, A3)
