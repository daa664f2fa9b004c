"""The offline swing planner: discretisation, terminal pose, and a planned swing checked
against the nonlinear model integrated independently (scipy DOP853)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from brachiation_cosim import model
from brachiation_cosim.controllers import discrete_model as dm
from brachiation_cosim.controllers import swing_continuation as sc
from brachiation_cosim.controllers import swing_planner as sp
from brachiation_cosim.controllers.tuned import TunedSettings, swing_problem

PARAMS = model.RobotParameters()


def test_rk4_jacobians_match_finite_differences() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 1.0, (6, 4))
    u = rng.normal(0.0, 5.0, 4)
    h = 0.01
    _, a, b = dm.rk4_step_with_jacobians(x, u, h, PARAMS)
    eps = 1e-6
    for j in range(6):
        dx = np.zeros((6, 1))
        dx[j] = eps
        fd = (dm.rk4_step(x + dx, u, h, PARAMS) - dm.rk4_step(x - dx, u, h, PARAMS)) / (2 * eps)
        np.testing.assert_allclose(a[:, :, j], fd.T, rtol=1e-6, atol=1e-8)
    fd_u = (dm.rk4_step(x, u + eps, h, PARAMS) - dm.rk4_step(x, u - eps, h, PARAMS)) / (2 * eps)
    np.testing.assert_allclose(b[:, :, 0], fd_u.T, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("spacing_in_l", [1.6, 1.8, 2.0])
def test_grasp_pose_puts_both_arm_tips_on_the_line(spacing_in_l: float) -> None:
    dx = spacing_in_l * PARAMS.l
    th1, th3 = sp.grasp_pose(dx, PARAMS)
    gripper = model.gripper_position(np.array([th1, 0.3, th3]), PARAMS)
    np.testing.assert_allclose(gripper, [dx, 0.0], atol=1e-12)
    shoulder = model.link_endpoints(np.array([th1, 0.3, th3]), PARAMS)["shoulder"]
    assert shoulder[1] <= 0.0  # the shoulder hangs below the line


def test_grasp_pose_rejects_unreachable_spacing() -> None:
    with pytest.raises(ValueError, match="target_dx"):
        sp.grasp_pose(2.1 * PARAMS.l, PARAMS)


def test_unwrap_to_picks_the_nearest_representation() -> None:
    state = np.array([math.pi - 1e-4, 0.2, -0.1, 1.0, 2.0, 3.0])
    reference = model.PAPER_START_STATE
    unwrapped = dm.unwrap_to(state, reference)
    np.testing.assert_allclose(unwrapped[0], -math.pi - 1e-4)
    np.testing.assert_allclose(unwrapped[1:], state[1:])


@pytest.fixture(scope="module")
def first_swing() -> tuple[sp.SwingProblem, sp.SwingPlan]:
    problem = swing_problem(TunedSettings(), 2 * PARAMS.l, tuple(model.PAPER_START_STATE))
    return problem, sc.plan_first_swing(problem, PARAMS)


def test_planner_converges_to_the_terminal_condition(first_swing) -> None:
    problem, plan = first_swing
    assert plan.converged, plan.history[-5:]
    assert plan.max_defect < problem.tolerance
    th1, th3 = sp.grasp_pose(problem.target_dx, PARAMS)
    final = plan.final_state
    assert abs(final[0] - th1) < 1e-3 and abs(final[2] - th3) < 1e-3
    assert abs(final[0] + final[1] - problem.terminal_body_angle) < 1e-3


def test_planned_swing_respects_bounds(first_swing) -> None:
    problem, plan = first_swing
    assert np.max(np.abs(plan.torques)) <= problem.torque_limit + 1e-9
    # theta1 starts exactly on -pi (the paper's pose): allow round-off there only.
    assert np.max(np.abs(plan.states[:3])) <= math.pi + 1e-6
    assert np.max(np.abs(plan.states[1:3])) <= math.pi - problem.joint_margin + 1e-6
    # The free gripper does not rise above the support line before the grasp.
    height = model.gripper_position(plan.states[:3, 1:-1], PARAMS)[1]
    assert np.max(height) < 1e-4


def test_planned_swing_reaches_the_target_in_the_nonlinear_model(first_swing) -> None:
    """The plan's torques, held per sample, drive scipy's DOP853 integration of the model to
    the target: distance <= 0.01 m, speed <= 0.1 m/s (the issue's criteria), open loop."""
    problem, plan = first_swing
    states = sp.simulate_open_loop(plan, PARAMS, rtol=1e-9, atol=1e-9)
    # RK4 at 10 ms is close to the exact flow: the two agree to well below a millimetre.
    assert np.max(np.abs(states - plan.states)) < 1e-3
    final = states[:, -1]
    gripper = model.gripper_position(final[:3], PARAMS)
    assert np.hypot(gripper[0] - problem.target_dx, gripper[1]) <= 0.01
    assert np.linalg.norm(model.gripper_velocity(final, PARAMS)) <= 0.1


def test_replan_warm_started_with_feedback_converges(first_swing) -> None:
    """A swing re-planned from a start off the stored one (rates 0.3-1 rad/s off, the size
    of a grasp-timing error): replaying the stored torques with the stored swing's LQR
    feedback keeps the first iterate near it, and the SQP converges in a few iterations;
    replayed open loop, the first iterate is far off."""
    problem, plan = first_swing
    start = np.asarray(problem.start_state) + np.array([0.0, 0.0, 0.0, 0.4, -0.3, 0.5])
    moved = replace(problem, start_state=tuple(start), max_iterations=15)
    with_feedback = sp.plan_swing(
        moved, PARAMS, plan.states, plan.torques, warm_start_feedback=True
    )
    open_loop = sp.plan_swing(
        replace(moved, max_iterations=1), PARAMS, plan.states, plan.torques
    )
    assert with_feedback.converged, with_feedback.history
    assert with_feedback.history[0] < open_loop.history[0]


def test_a_converged_plan_with_its_shift_is_a_fixed_point(first_swing) -> None:
    """Re-planned from its own start with its own problem and terminal shift (the
    multiplier estimate), a converged plan stays converged at once; from a zero shift the
    first iterate carries the penalty's residual again."""
    _, plan = first_swing
    again = sp.plan_swing(
        plan.problem, PARAMS, plan.states, plan.torques, initial_shift=plan.terminal_shift
    )
    assert again.converged and again.iterations <= 2, again.history
    cold = sp.plan_swing(replace(plan.problem, max_iterations=1), PARAMS, plan.states,
                         plan.torques)
    assert cold.history[0] > again.history[0]


def test_a_shift_of_the_wrong_size_is_refused(first_swing) -> None:
    problem, plan = first_swing
    with pytest.raises(ValueError, match="initial_shift has 2 values"):
        sp.plan_swing(problem, PARAMS, plan.states, plan.torques, initial_shift=np.zeros(2))


def test_trust_region_step_leaves_out_only_rows_it_cannot_reach() -> None:
    # A random strictly convex subproblem with 60 rows, most of them far from their bounds:
    # the step with the unreachable rows left out is the step of the full QP (solved here by
    # ProxQP with every row), and it respects every row.
    from proxsuite import proxqp

    rng = np.random.default_rng(7)
    n, rows_count, trust = 12, 60, 0.5
    root = rng.normal(size=(n, n))
    hessian = root @ root.T + 0.1 * np.eye(n)
    gradient = rng.normal(size=n) * 10.0
    rows = rng.normal(size=(rows_count, n))
    reach = np.abs(rows).sum(axis=1) * trust
    # A third of the rows can be reached from the box, the rest lie beyond it.
    near = np.arange(rows_count) % 3 == 0
    lower = np.where(near, -0.2 * reach, -2.0 * reach)
    upper = np.where(near, 0.3 * reach, 2.0 * reach)
    box = np.full(n, trust)
    step = sp._trust_region_step(hessian, gradient, rows, lower, upper, reach, box)

    full = proxqp.dense.QP(n, 0, rows_count, True)
    full.settings.eps_abs = 1e-9
    full.settings.verbose = False
    full.init(hessian, gradient, None, None, rows, lower, upper, -box, box)
    full.solve()
    np.testing.assert_allclose(step, full.results.x, atol=1e-7)
    values = rows @ step
    assert np.all(values >= lower - 1e-8) and np.all(values <= upper + 1e-8)
    assert np.all(np.abs(step) <= trust + 1e-9)
    # The near rows bind: the test would see a step that ignored them.
    binding = np.isclose(values, upper, atol=1e-7) | np.isclose(values, lower, atol=1e-7)
    assert np.any(binding[near])
