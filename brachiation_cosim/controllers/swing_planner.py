"""The ``tuned`` controller's planner of one swing: sequential linearisation, ProxQP subproblems.

The module holds what a swing is (:class:`SwingProblem`, :class:`SwingPlan`), the planner's
numerical settings (:class:`PlannerOptions`), the terminal condition (:func:`grasp_pose`,
:func:`is_bent`), the body-PD seed, the planner (:func:`plan_swing`) and a check of a plan
against the nonlinear model (:func:`simulate_open_loop`). The continuations that find the
gait's swings with this planner are :mod:`.swing_continuation`; the swings of several
transfers, :mod:`.gait`.

The paper's successive-linearisation idea, applied to the whole swing instead of a 20 ms
window. A swing (release to grasp, ``duration_s``) is a torque sequence, one value per
controller sample T, held between samples; the model is the controller's own nonlinear model
integrated by classical RK4 with step T (:mod:`.discrete_model`, so the plan is exactly what
a zero-order-hold plant does, up to RK4's error). :func:`plan_swing` finds it by
*pre-stabilised single shooting*, the idea of iterative LQR with a QP in place of the
unconstrained backward pass: each iterate is a rollout under
``u_k = U_k + dv_k + K_k (x_k - xbar_k)`` (``K`` a time-varying LQR gain along the previous
iterate), the rollout's exact RK4 Jacobians give the closed-loop sensitivities, and the
Gauss-Newton QP in ``dv`` is solved by ProxQP's dense backend inside a trust region. The
feedback keeps rollouts of this chaotic system (two passive joints) near the linear
prediction (docs/tuned_controller.md, Design, compares the alternatives).

Terminal condition. At ``target_dx = 2 l`` the grasp pose is the stretched arm
``(theta1, theta3) = (0, 0)``, a singularity of the gripper position (its x-derivative
vanishes), so a linearised position condition would be degenerate. It is posed in joint space:
``theta1 = -alpha``, ``theta3 = 2 alpha`` with ``alpha = arccos(target_dx / (2 l))``
(shoulder below the line, both arm tips on it): regular for every spacing. The gripper's
vertical speed there is ``+terminal_speed`` (a slow upward approach, so that the FMU's
capture, ``y_ee`` crossing ``-capture_tolerance`` upwards, fires), and over the last
``approach_samples`` samples the gripper velocity is pulled towards ``(0, terminal_speed)``:
the capture fires a few samples before the planned end, so the approach must be slow for a
while. The absolute body angle at the grasp is ``terminal_body_angle``: after the
relabelling the body angle becomes ``theta2 - theta3 - pi``, so a body ending along the arm
(theta2 ~ 0, what the free terminal gives) would start the next swing folded at the joint
limit (theta2 ~ +-pi). The terminal condition is a heavy quadratic penalty with an
augmented-Lagrangian shift (exact at convergence, and the QP is always feasible).

Seed: a rollout with a PD moving the body smoothly to its terminal angle (a physically
sensible swing; the free swing is chaotic). The method converges to *a* local optimum; from
other seeds or for other settings it may not converge at all, which
:attr:`SwingPlan.converged` reports.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from proxsuite import proxqp

from .. import model
from ..generated import robot_equations as eq
from ..model import RobotParameters
from .discrete_model import (
    closed_loop_sensitivities,
    lqr_recursion,
    rk4_step,
    rk4_step_with_jacobians,
    rollout_with_feedback,
)

__all__ = [
    "SwingProblem",
    "SwingPlan",
    "PlannerOptions",
    "DEFAULT_PLANNER_OPTIONS",
    "grasp_pose",
    "is_bent",
    "plan_swing",
    "simulate_open_loop",
]


@dataclass(frozen=True)
class SwingProblem:
    """One swing to plan.

    Attributes
    ----------
    start_state : tuple of 6 floats
        State at the release, support frame (rad, rad/s).
    target_dx : float
        Target distance of the grasp ahead of the pivot along the line, m (0 < dx <= 2 l).
    duration_s : float
        Swing duration, s (fixed; choose it near the natural half swing, see the docs).
    sample_time_s : float
        The controller's sample time, s: the RK4 step, one torque per sample.
    torque_limit : float
        Bound on the planned torque, N m (below tau_max leaves room for feedback).
    joint_margin : float
        theta2 and theta3 are kept within ``pi - joint_margin``, rad.
    terminal_speed : float
        Upward gripper speed at the end of the swing, m/s.
    terminal_body_angle : float or None
        Absolute body angle theta1 + theta2 at the grasp, rad (None: free).
    terminal_state : tuple of 6 floats or None
        If given, the complete terminal state (overrides the joint-space terminal condition).
    terminal_height : float
        Height of the gripper above the support line at the end of the swing, m (0: on it).
        The FMU captures at a fixed world height (``-capture_tolerance``) and the new pivot
        holds there, so from the second swing on the capture height is the support line
        itself; those swings end a little above it (``later_end_height`` of the tuned
        controller's settings).
    approach_samples, approach_weight : int, float
        Over the last ``approach_samples`` samples the gripper velocity is pulled towards
        ``(0, terminal_speed)`` with weight ``approach_weight`` (s^2/m^2): the FMU captures the
        gripper ``capture_tolerance`` below the line, i.e. a few samples before the end, so the
        approach must be slow for a while, not only at the last sample.
    effort_weight : float
        Weight of the integral of u^2, 1/(N^2 m^2 s).
    terminal_rate_weight : float
        Weight of |omega|^2 at the grasp (free terminal only), s^2/rad^2.
    terminal_offset : tuple of floats or None
        Added to the values of the terminal condition (same order as its rows): the
        continuation of :func:`.swing_continuation.plan_terminal_continuation` starts where
        a seed ends and moves the offset to zero. None: no offset.
    max_iterations : int
        SQP iteration limit.
    tolerance : float
        Convergence: the largest defect (rad, rad/s) and the largest step must fall below it.
    carry_shift : bool
        Numerics of :func:`.swing_continuation.plan_terminal_continuation` (the bent gait):
        every continuation step starts from the augmented-Lagrangian shift of the plan it is
        warm-started from (its multiplier estimate), not from zero (see
        :func:`.swing_continuation.plan_bent_swing`).
    """

    start_state: tuple[float, ...] = tuple(model.PAPER_START_STATE)
    target_dx: float = 1.0
    duration_s: float = 1.4
    sample_time_s: float = 0.01
    torque_limit: float = 20.0
    joint_margin: float = 0.05
    terminal_speed: float = 0.04
    terminal_body_angle: float | None = -0.6
    terminal_state: tuple[float, ...] | None = None
    terminal_height: float = 0.0
    approach_samples: int = 10
    approach_weight: float = 1e3
    effort_weight: float = 1.0
    terminal_rate_weight: float = 1.0
    terminal_offset: tuple[float, ...] | None = None
    max_iterations: int = 60
    tolerance: float = 1e-4
    carry_shift: bool = True


@dataclass
class SwingPlan:
    """A planned swing at the controller's sample resolution.

    Attributes
    ----------
    times : ndarray, shape (n + 1,)
        Time since the release, s.
    states : ndarray, shape (6, n + 1)
        Planned states (RK4 of the planning model), support frame.
    torques : ndarray, shape (n,)
        Torque held from ``times[k]`` to ``times[k + 1]``, N m.
    converged : bool
        Whether the SQP met its tolerance.
    iterations : int
        SQP iterations used.
    max_defect : float
        Largest remaining shooting/terminal defect.
    effort : float
        Integral of u^2 over the swing, N^2 m^2 s.
    solve_time_s : float
        Wall time of the planning, s.
    history : list of float
        Largest defect after every iteration.
    problem : SwingProblem or None
        The problem this plan was planned for (its terminal weights included): a re-plan
        from another start state changes only the start, or it would warm-start from a plan
        that solves a different problem.
    terminal_shift : ndarray or None
        The augmented-Lagrangian shift of the terminal target at the end (part of the
        solver's state, like a multiplier estimate; see :func:`plan_swing`).
    """

    times: NDArray[np.float64]
    states: NDArray[np.float64]
    torques: NDArray[np.float64]
    converged: bool
    iterations: int
    max_defect: float
    effort: float
    solve_time_s: float
    history: list[float] = field(default_factory=list)
    problem: SwingProblem | None = None
    terminal_shift: NDArray[np.float64] | None = None

    @property
    def sample_time(self) -> float:
        return float(self.times[1] - self.times[0])

    @property
    def final_state(self) -> NDArray[np.float64]:
        return self.states[:, -1]


@dataclass(frozen=True)
class PlannerOptions:
    """Numerical settings of :func:`plan_swing`: penalties, trust region, stopping, ProxQP.

    What a swing must do is its :class:`SwingProblem`; these settings only decide how the
    SQP gets there. The defaults are the values every plan of the tuned controller uses (the
    measurements of docs/tuned_controller.md are taken with them).

    Attributes
    ----------
    terminal_weight : float
        Weight of the squared shifted terminal residual ``|R x_n - values + shift|^2``, per
        unit of each row squared (1/rad^2, s^2/rad^2, s^2/m^2). Large enough that the
        residual left at the optimum is far below the controller's tolerances, small enough
        to keep the Gauss-Newton Hessian well conditioned (the augmented-Lagrangian shift
        removes the rest).
    penalty_weight : float
        Weight of the squared bound violations: joint bounds (1/rad^2) and the gripper above
        its end height (1/m^2). Chosen like ``terminal_weight``: violations of the optimum far
        below the tolerances, Hessian still well conditioned.
    terminal_lqr_scale : float
        Terminal weight of the LQR recursion that gives the rollouts' feedback gains, as a
        multiple of its stage weight ``_ROLLOUT_Q`` (dimensionless): the feedback holds the
        final state, on which the terminal condition acts, more firmly than the states on
        the way.
    initial_damping : float
        Levenberg-Marquardt damping ``lm`` of the first subproblem, added as ``lm * |dv|^2``,
        1/(N^2 m^2). Small against the cost's curvature, so the first step is nearly the
        Gauss-Newton step.
    min_damping : float
        Floor of ``lm``, 1/(N^2 m^2): keeps the subproblem's Hessian strictly positive
        definite where the Gauss-Newton Hessian is singular.
    damping_decrease : float
        ``lm`` is divided by this after a step whose ratio exceeds ``expand_ratio``
        (dimensionless): a good model needs less damping.
    damping_increase : float
        ``lm`` is multiplied by this after a rejected step (dimensionless): the damping
        grows faster than it falls, so a run of rejected steps moves towards short
        gradient steps.
    initial_trust : float
        Trust radius of the first subproblem, the bound on every ``|dv_k|``, N m. A quarter
        of the default torque limit: the first steps may change the seed's torques a lot.
    min_trust : float
        The step search of one iteration gives up below this trust radius, N m: more than
        seven orders of magnitude below ``initial_trust``, where no further shrinking is
        expected to find a decrease.
    trust_growth : float
        Factor of the trust radius after a step whose ratio exceeds ``expand_ratio``
        (dimensionless): the classic doubling of the ratio rule.
    max_trust_per_torque_limit : float
        The trust radius grows to at most this multiple of ``SwingProblem.torque_limit``
        (dimensionless): a step of ``2 torque_limit`` spans the whole torque range, so a
        larger box would add nothing.
    expand_ratio : float
        Ratio of actual to predicted cost decrease above which the trust radius grows and the
        damping falls (dimensionless): the classic 3/4 of the ratio rule.
    shrink_ratio : float
        Ratio below which an accepted step shrinks the trust radius (dimensionless): the
        classic 1/4 of the ratio rule.
    trust_shrink : float
        Factor of the trust radius after an accepted step with a ratio below
        ``shrink_ratio`` (dimensionless): the classic halving of the ratio rule.
    reject_shrink : float
        Factor of the trust radius after a rejected step (dimensionless): smaller than
        ``trust_shrink``, because a rejected step shows the linear model failing at that
        radius, a poor accepted one only its inaccuracy.
    min_step : float
        The SQP stops when the largest ``|dv_k|`` of an accepted step is below this, N m:
        the iterates no longer move.
    bound_tolerance : float
        A plan counts as converged only with every joint-bound violation below this, rad:
        the bounds are penalties, so a tiny violation remains; this one is far below the
        joint margin (``SwingProblem.joint_margin``).
    qp_eps_abs : float
        ProxQP's absolute accuracy ``eps_abs`` on its primal and dual residuals: solved
        tightly, the ratio test judges the linear model, not the QP's error.
    qp_eps_primal_inf : float
        ProxQP's primal infeasibility threshold ``eps_primal_inf`` (dimensionless): small
        enough to switch the test off, because ``dv = 0`` is feasible by construction (see
        :func:`_trust_region_step`).
    qp_max_iter : int
        ProxQP's limit ``max_iter`` on its outer iterations: an unfinished QP still gives a
        trial step, which the ratio test of :func:`plan_swing` judges.
    qp_max_iter_in : int
        ProxQP's limit ``max_iter_in`` on the inner iterations of each outer one: with the
        default limit (1500) the inner loop can run for tens of seconds on a nearly
        infeasible subproblem (docs/tuned_controller.md, Design notes).
    """

    terminal_weight: float = 1e4
    penalty_weight: float = 1e4
    terminal_lqr_scale: float = 100.0
    initial_damping: float = 1e-3
    min_damping: float = 1e-9
    damping_decrease: float = 3.0
    damping_increase: float = 4.0
    initial_trust: float = 5.0
    min_trust: float = 1e-7
    trust_growth: float = 2.0
    max_trust_per_torque_limit: float = 2.0
    expand_ratio: float = 0.75
    shrink_ratio: float = 0.25
    trust_shrink: float = 0.5
    reject_shrink: float = 0.3
    min_step: float = 1e-7
    bound_tolerance: float = 1e-6
    qp_eps_abs: float = 1e-9
    qp_eps_primal_inf: float = 1e-14
    qp_max_iter: int = 300
    qp_max_iter_in: int = 100


#: The settings :func:`plan_swing` uses unless given others.
DEFAULT_PLANNER_OPTIONS = PlannerOptions()


def grasp_pose(
    target_dx: float, params: RobotParameters, height: float = 0.0
) -> tuple[float, float]:
    """(theta1, theta3) with the free arm tip ``target_dx`` ahead and ``height`` above the pivot.

    Shoulder below the line, rad. With ``height`` = 0 both arm tips are on the line. A small
    positive ``height`` (metres, of the order of the FMU's capture tolerance) tilts the pose
    up; if the point is out of reach (``hypot(dx, height) > 2 l``, e.g. at dx = 2 l), the tip
    is moved back along the line to the reach, at most ``height^2 / (4 l)`` (0.5 um for 1 mm).

    Raises
    ------
    ValueError
        If the spacing is not in (0, 2 l], or the height is not below l.
    """
    ratio = target_dx / (2.0 * params.l)
    if not 0.0 < ratio <= 1.0 + 1e-12:
        raise ValueError(f"target_dx={target_dx} m must lie in (0, 2 l = {2 * params.l} m]")
    if not abs(height) < params.l:
        raise ValueError(f"height={height} m must be smaller than l = {params.l} m")
    reach = min(math.hypot(target_dx, height), 2.0 * params.l)
    alpha = math.acos(min(reach / (2.0 * params.l), 1.0))
    tilt = math.asin(height / reach)
    return tilt - alpha, 2.0 * alpha


def is_bent(target_dx: float, params: RobotParameters) -> bool:
    """Whether the grasp pose at this spacing is bent (regular), not stretched (2 l)."""
    return target_dx < 2.0 * params.l * (1.0 - 1e-9)


def _terminal_rows(problem: SwingProblem, params: RobotParameters) -> tuple[NDArray, NDArray]:
    """Terminal condition as linear rows on the final state: ``rows @ x_n = values``."""
    rows, values = _terminal_target(problem, params)
    if problem.terminal_offset is not None:
        values = values + np.asarray(problem.terminal_offset, dtype=float)
    return rows, values


def _terminal_target(problem: SwingProblem, params: RobotParameters) -> tuple[NDArray, NDArray]:
    if problem.terminal_state is not None:
        return np.eye(6), np.asarray(problem.terminal_state, dtype=float)
    th1, th3 = grasp_pose(problem.target_dx, params, problem.terminal_height)
    jac = model.gripper_jacobian(np.array([th1, 0.0, th3]), params)  # (2, 3), fixed pose
    rows = [np.eye(6)[0], np.eye(6)[2]]
    values = [th1, th3]
    if problem.terminal_body_angle is not None:
        rows.append(np.eye(6)[1])
        values.append(problem.terminal_body_angle - th1)
    speed = (0.0, problem.terminal_speed)
    for i in range(2):
        # At the stretched pose the x-row vanishes (the singularity): drop it then.
        if np.linalg.norm(jac[i]) > 1e-6 * params.l:
            rows.append(np.concatenate([np.zeros(3), jac[i]]))
            values.append(speed[i])
    return np.array(rows), np.array(values)


#: Gains of the body PD that seeds the planner (N m/rad, N m s/rad): stiff enough to keep
#: the body near its planned relative angle, so that the robot first swings roughly like one
#: rigid pendulum (the free arm follows loosely), a physically sensible start for the SQP. A
#: kinematic interpolation of all joints is not (the passive joints cannot follow it), and the
#: free swing (u = 0) is chaotic.
_HOLD_KP = 200.0
_HOLD_KD = 20.0


def _terminal_body_relative(problem: SwingProblem, params: RobotParameters) -> float | None:
    """The planned terminal theta2 (relative body angle), rad, if the terminal fixes it."""
    if problem.terminal_state is not None:
        return float(problem.terminal_state[1])
    if problem.terminal_body_angle is None:
        return None
    th1 = grasp_pose(problem.target_dx, params, problem.terminal_height)[0]
    return problem.terminal_body_angle - th1


def _body_hold_rollout(
    problem: SwingProblem, n: int, params: RobotParameters, absolute: bool = False
) -> tuple[NDArray, NDArray]:
    """Rollout with a PD moving the body smoothly from its start to its terminal angle.

    The planner's initial iterate (dynamically consistent: a rollout of the RK4 model). The
    PD acts on the relative angle theta2 (``absolute=False``, suits the start pose, where the
    body lies along arm 1) or on the absolute body angle theta1 + theta2 (``absolute=True``,
    suits a post-grasp start, where the body must keep its direction while arm 1 turns).
    """
    start = np.asarray(problem.start_state, dtype=float)
    h = problem.sample_time_s
    limit = problem.torque_limit
    end = _terminal_body_relative(problem, params)
    end = start[1] if end is None else end
    if absolute:
        theta1_end = (
            problem.terminal_state[0] if problem.terminal_state is not None
            else grasp_pose(problem.target_dx, params, problem.terminal_height)[0]
        )
        first, last = start[0] + start[1], theta1_end + end
    else:
        first, last = start[1], end
    states = np.empty((6, n + 1))
    torques = np.empty(n)
    states[:, 0] = start
    x = start
    for k in range(n):
        s = k / n
        desired = first + (last - first) * (3 * s**2 - 2 * s**3)
        rate = (last - first) * (6 * s - 6 * s**2) / problem.duration_s
        if absolute:
            u = -_HOLD_KP * (x[0] + x[1] - desired) - _HOLD_KD * (x[3] + x[4] - rate)
        else:
            u = -_HOLD_KP * (x[1] - desired) - _HOLD_KD * (x[4] - rate)
        u = min(max(u, -limit), limit)
        torques[k] = u
        x = rk4_step(x, u, h, params)
        states[:, k + 1] = x
    return states, torques


#: Weights of the stabilising feedback used inside the planner's rollouts (state scaled in
#: rad and rad/s, torque in N m): stiff enough to keep the chaotic free swing near the
#: previous iterate, soft enough not to saturate the motor.
_ROLLOUT_Q = np.diag([10.0, 10.0, 10.0, 1.0, 1.0, 1.0])
_ROLLOUT_R = 0.1


#: Augmented-Lagrangian update of the terminal shift in :func:`plan_swing`: after every
#: accepted step whose terminal residual (rad, rad/s) is below ``SHIFT_UPDATE_LEVEL``, and,
#: with ``update_shift_at_stalls``, after a stall: the residual below ``SHIFT_STALL_LEVEL``
#: but reduced by less than ``1 - SHIFT_STALL_RATIO`` over the last
#: ``SHIFT_STALL_ITERATIONS`` iterations (and no update within them).
SHIFT_UPDATE_LEVEL = 1e-2
SHIFT_STALL_LEVEL = 0.1
SHIFT_STALL_ITERATIONS = 3
SHIFT_STALL_RATIO = 0.98


def _trust_region_step(
    hessian: NDArray,
    gradient: NDArray,
    rows: NDArray,
    lower: NDArray,
    upper: NDArray,
    reach: NDArray,
    box: NDArray,
    options: PlannerOptions = DEFAULT_PLANNER_OPTIONS,
) -> NDArray:
    """The step of one SQP subproblem of :func:`plan_swing`, by ProxQP.

    minimise ``0.5 dv' hessian dv + gradient' dv`` s.t. ``lower <= rows dv <= upper`` and
    ``|dv| <= box``, where ``reach`` bounds ``|rows dv|`` over the box. Rows that no step
    inside the box can bring to a bound (``lower <= -reach`` and ``upper >= reach``) are
    left out of the QP: that changes neither its feasible set nor its solution, and most
    rows (the joint bounds far from pi, the gripper far below the line) drop out, so the
    QP is smaller and faster. ``dv = 0`` is feasible by construction (the rows are relaxed
    to their current violation), so ProxQP's infeasibility test is switched off: at its
    default threshold it declares some of these QPs infeasible and returns a step far from
    their optimum, which the ratio test then rejects or takes as a poor step. The numbers:
    docs/tuned_controller.md, Design notes. ProxQP's accuracy and iteration limits are the
    ``qp_*`` fields of ``options``.
    """
    live = (lower > -reach) | (upper < reach)
    qp = proxqp.dense.QP(hessian.shape[0], 0, int(np.count_nonzero(live)), True)
    qp.settings.eps_abs = options.qp_eps_abs
    qp.settings.eps_primal_inf = options.qp_eps_primal_inf
    # An unfinished QP still gives a trial step; the ratio test of plan_swing judges it.
    qp.settings.max_iter = options.qp_max_iter
    # ProxQP bounds only its outer iterations by max_iter; unbounded, the inner loop
    # (default 1500 per outer step) can run for tens of seconds on a nearly infeasible
    # subproblem (docs/tuned_controller.md, Design notes).
    qp.settings.max_iter_in = options.qp_max_iter_in
    qp.settings.verbose = False
    qp.init(hessian, gradient, None, None, rows[live], lower[live], upper[live], -box, box)
    qp.solve()
    return np.array(qp.results.x)


def _approach_sensitivity(
    states: NDArray, sens: NDArray, n: int, n_approach: int, params: RobotParameters
) -> NDArray:
    """Sensitivity of the gripper velocity over the approach window to ``dv`` in :func:`plan_swing`.

    The window is the last ``n_approach`` samples of ``states`` (6, n + 1); ``sens`` are the
    closed-loop state sensitivities (n + 1, 6, n). The velocity ``J(theta) omega`` is
    linearised in the whole state (through the gripper position's Hessian for theta).
    Returns the rows, shape (2 n_approach, n), sample by sample, x before y.
    """
    window = states[:, n + 1 - n_approach :]
    jac_w = model.gripper_jacobian(window[:3], params)  # (2, 3, L)
    hess_w = eq.gripper_position_hessian(params.physical, window[:3]).reshape(
        2, 3, 3, n_approach
    )
    dv_dtheta = np.einsum("ikjl,kl->ijl", hess_w, window[3:])
    dv_dx = np.concatenate([dv_dtheta, jac_w], axis=1)  # (2, 6, L)
    return np.einsum("ijl,lja->lia", dv_dx, sens[n + 1 - n_approach :]).reshape(
        2 * n_approach, n
    )


def _linearised_bounds(
    states: NDArray,
    torques: NDArray,
    sens: NDArray,
    du: NDArray,
    n: int,
    limit: float,
    theta_high: NDArray,
    ceiling: float,
    params: RobotParameters,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """The bounds of one SQP subproblem of :func:`plan_swing`, linearised in ``dv``.

    ``sens`` (n + 1, 6, n) and ``du`` (n, n) are the closed-loop sensitivities of the states
    and torques; the bounds are ``|u_k| <= limit``, ``|theta| <= theta_high`` at every
    sample after the start and the gripper not above ``ceiling`` before the end.

    Returns
    -------
    o_rows, o_values : ndarray
        The violated joint and height bounds, as rows on ``dv`` and their violations (for
        the Gauss-Newton penalty).
    c_matrix, c_low, c_high : ndarray
        The constraint rows (torques, joints, heights) and their bounds on ``c_matrix dv``,
        each relaxed to its current violation so that ``dv = 0`` is feasible.
    """
    thetas = states[:3, 1:]
    s_theta = sens[1:, :3]  # (n, 3, n)
    jac_y = model.gripper_jacobian(states[:3, 1:-1], params)[1]  # (3, n - 1)
    # Heights above the planned end height: the gripper stays below it until the end.
    height = model.gripper_position(states[:3, 1:-1], params)[1] - ceiling
    s_height = np.einsum("ik,kij->kj", jac_y, sens[1:-1, :3])
    # Bound violations: penalised (Gauss-Newton) and their rows relaxed (below).
    over_i, over_k = np.nonzero(np.abs(thetas) > theta_high[:, None])
    rows = [np.sign(thetas[over_i, over_k])[:, None] * s_theta[over_k, over_i]]
    values = [np.abs(thetas[over_i, over_k]) - theta_high[over_i]]
    above = np.nonzero(height > 0)[0]
    rows.append(s_height[above])
    values.append(height[above])
    o_rows = np.concatenate(rows)
    o_values = np.concatenate(values)
    c_matrix = np.concatenate([du, s_theta.transpose(1, 0, 2).reshape(3 * n, n), s_height])
    c_low = np.concatenate([
        -limit - torques,
        (np.minimum(-theta_high[:, None], thetas) - thetas).ravel(),
        np.full(n - 1, -1e20),
    ])
    c_high = np.concatenate([
        limit - torques,
        (np.maximum(theta_high[:, None], thetas) - thetas).ravel(),
        np.maximum(0.0, height) - height,
    ])
    return o_rows, o_values, c_matrix, c_low, c_high


def plan_swing(
    problem: SwingProblem,
    params: RobotParameters,
    initial_states: NDArray | None = None,
    initial_torques: NDArray | None = None,
    absolute_guess: bool = False,
    warm_start_feedback: bool = False,
    initial_shift: NDArray | None = None,
    update_shift_at_stalls: bool = False,
    *,
    options: PlannerOptions = DEFAULT_PLANNER_OPTIONS,
) -> SwingPlan:
    """Plan a swing by sequential linearisation with ProxQP subproblems.

    Pre-stabilised single shooting (the idea of iterative LQR, with a QP instead of the
    unconstrained backward pass): every iterate is a rollout of the RK4 model under
    ``u_k = U_k + dv_k + K_k (x_k - xbar_k)``, where ``K_k`` is a time-varying LQR gain along
    the previous iterate ``(xbar, U)``. The feedback keeps the rollouts of this chaotic
    system (the free arm and the holding joint are passive) close to the linear prediction,
    so the Gauss-Newton step is meaningful far from a solution. The subproblem in ``dv`` (one
    torque per sample) is a dense QP solved by ProxQP:

    * cost ``effort_weight * T * |u|^2 + terminal_weight * |R x_n - values|^2`` (terminal
      condition as a heavy penalty, so the QP is always feasible)
      ``+ terminal_rate_weight * |omega_n|^2`` for a free terminal
      ``+ penalty_weight * |bound violations|^2``
      ``+ lm * |dv|^2`` (Levenberg-Marquardt), all linearised through the closed-loop
      sensitivities;
    * constraints ``|u_k| <= torque_limit`` on the linearised closed-loop torques, the
      joint bounds and the gripper not above the line at every sample (linearised, relaxed
      to their current violation so that ``dv = 0`` stays feasible), ``|dv| <= trust``.

    A step is accepted when the rollout's true cost decreases; ``trust`` and ``lm`` follow
    the classic ratio rule. Without a previous plan the first rollout is the body-PD one
    (:func:`_body_hold_rollout`: the body moved smoothly to its terminal angle). The weights
    ``terminal_weight`` and ``penalty_weight``, the ratio rule's thresholds and factors and
    the stopping thresholds are fields of ``options`` (:class:`PlannerOptions`).

    Parameters
    ----------
    problem : SwingProblem
        What to plan.
    params : RobotParameters
        The controller's model of the robot.
    initial_states, initial_torques : ndarray, optional
        A previous plan to start from (states (6, n + 1) and torques (n,)); its torques are
        replayed open loop from the problem's start. Default: the body-PD rollout.
    absolute_guess : bool
        Which body-PD rollout seeds the planner (see :func:`_body_hold_rollout`).
    warm_start_feedback : bool
        Replay the previous plan's torques with its LQR feedback ``K (x - x_prev)`` instead of
        open loop. From a start a little off the previous plan's (a re-plan at a grasp) the
        open-loop replay drifts far from it within the swing; the feedback keeps the first
        iterate near it, so fewer iterations are needed.
    initial_shift : ndarray, optional
        The terminal-target shift to start from (``SwingPlan.terminal_shift`` of the plan
        warm-started from, one value per terminal row; default zero). Started from zero, a
        re-plan of a converged bent swing from its own start can stall just above
        ``SHIFT_UPDATE_LEVEL``, where the shift is never updated (docs/tuned_controller.md,
        Design notes).
    update_shift_at_stalls : bool
        Also update the shift when the iterates stall above ``SHIFT_UPDATE_LEVEL`` (the
        method of multipliers proper: a stall is a minimum of the current penalty, and only
        a new shift reduces its residual further). Used only by the second try of
        :func:`.swing_continuation.plan_bent_swing`, for a bent swing the first try did not
        find; the stretched gait is planned without it (docs/tuned_controller.md, "The
        multiplier travels with the continuation").
    options : PlannerOptions, keyword-only
        The planner's numerical settings (default: ``DEFAULT_PLANNER_OPTIONS``).

    Returns
    -------
    SwingPlan
    """
    started = time.perf_counter()
    h = problem.sample_time_s
    n = int(round(problem.duration_s / h))
    if n < 4:
        raise ValueError(f"duration_s={problem.duration_s} s is too short for the sample time")
    start = np.asarray(problem.start_state, dtype=float)
    term_rows, term_values = _terminal_rows(problem, params)
    inner = np.pi - problem.joint_margin
    theta_high = np.array([np.pi, inner, inner])
    free_terminal = problem.terminal_state is None
    # The gripper stays below its end height before the end, and below the line: a swing that
    # ends below the line (the first one ending just above its capture height, which is
    # below the line) starts on it, at the old rung.
    ceiling = max(problem.terminal_height, 0.0)
    # Penalty weights (PlannerOptions): large enough that the terminal residual and bound
    # violations of the optimum are far below the controller's tolerances (rad, rad/s),
    # small enough to keep the Gauss-Newton Hessian well conditioned.
    terminal_weight = options.terminal_weight
    # Augmented-Lagrangian shift of the terminal target: the penalty alone would leave a
    # residual of order (effort gradient) / terminal_weight; updating the shift by the
    # residual drives it to zero with a moderate, well-conditioned weight.
    shift = np.zeros(term_values.size)
    if initial_shift is not None:
        if np.size(initial_shift) != term_values.size:
            raise ValueError(
                f"initial_shift has {np.size(initial_shift)} values, the problem's terminal "
                f"condition {term_values.size} rows"
            )
        shift = np.array(initial_shift, dtype=float).reshape(-1)
    penalty_weight = options.penalty_weight
    limit = problem.torque_limit
    n_approach = min(problem.approach_samples, n)
    approach_target = np.array([0.0, problem.terminal_speed])[:, None]

    def approach_residual(states_: NDArray) -> NDArray:
        window = states_[:, n + 1 - n_approach :]
        return model.gripper_velocity(window, params) - approach_target  # (2, L)

    p_end = options.terminal_lqr_scale * _ROLLOUT_Q

    def rollout(nominal: NDArray, torques_: NDArray, gains_: NDArray) -> tuple[NDArray, NDArray]:
        return rollout_with_feedback(start, nominal, torques_, gains_, h, limit, params)

    def evaluate(states_: NDArray, torques_: NDArray) -> tuple[float, NDArray]:
        residual = term_rows @ states_[:, -1] - term_values
        shifted = residual + shift
        over = np.maximum(np.abs(states_[:3, 1:]) - theta_high[:, None], 0.0)
        height = np.maximum(
            model.gripper_position(states_[:3, 1:-1], params)[1] - ceiling, 0.0
        )
        value = (
            problem.effort_weight * h * float(torques_ @ torques_)
            + terminal_weight * float(shifted @ shifted)
            + penalty_weight * (float(np.sum(over**2)) + float(height @ height))
        )
        if free_terminal:
            value += problem.terminal_rate_weight * float(states_[3:, -1] @ states_[3:, -1])
        if n_approach:
            value += problem.approach_weight * float(np.sum(approach_residual(states_) ** 2))
        return value, residual

    if initial_states is None or initial_torques is None:
        states, torques = _body_hold_rollout(problem, n, params, absolute_guess)
    else:
        states = np.asarray(initial_states, dtype=float)
        torques = np.asarray(initial_torques, dtype=float)
        if warm_start_feedback:
            _, a_mat, b_mat = rk4_step_with_jacobians(states[:, :-1], torques, h, params)
            initial_gains = lqr_recursion(a_mat, b_mat, _ROLLOUT_Q, _ROLLOUT_R, p_end)[0]
        else:
            initial_gains = np.zeros((n, 1, 6))
        states, torques = rollout(states, torques, initial_gains)
    value, residual = evaluate(states, torques)

    lm = options.initial_damping
    trust = options.initial_trust
    history: list[float] = []
    converged = False
    iteration = 0
    last_update = 0
    eye_n = np.eye(n)
    for iteration in range(1, problem.max_iterations + 1):  # noqa: B007 - reported below
        _, a_mat, b_mat = rk4_step_with_jacobians(states[:, :-1], torques, h, params)
        gains = lqr_recursion(a_mat, b_mat, _ROLLOUT_Q, _ROLLOUT_R, p_end)[0]
        # Closed-loop sensitivities: dx_k = S_k dv, du_k = (K_k S_k + e_k) dv.
        sens, du = closed_loop_sensitivities(a_mat, b_mat, gains)
        s_term = term_rows @ sens[n]
        hess = 2.0 * problem.effort_weight * h * du.T @ du
        hess += 2.0 * terminal_weight * s_term.T @ s_term
        grad = 2.0 * problem.effort_weight * h * du.T @ torques
        grad += 2.0 * terminal_weight * s_term.T @ (residual + shift)
        if free_terminal:
            s_rate = sens[n, 3:]
            hess += 2.0 * problem.terminal_rate_weight * s_rate.T @ s_rate
            grad += 2.0 * problem.terminal_rate_weight * s_rate.T @ states[3:, -1]
        if n_approach:
            s_v = _approach_sensitivity(states, sens, n, n_approach, params)
            r_v = approach_residual(states).T.reshape(2 * n_approach)
            hess += 2.0 * problem.approach_weight * s_v.T @ s_v
            grad += 2.0 * problem.approach_weight * s_v.T @ r_v
        o_rows, o_values, c_matrix, c_low, c_high = _linearised_bounds(
            states, torques, sens, du, n, limit, theta_high, ceiling, params
        )
        if o_values.size:
            hess += 2.0 * penalty_weight * o_rows.T @ o_rows
            grad += 2.0 * penalty_weight * o_rows.T @ o_values
        row_reach = np.abs(c_matrix).sum(axis=1)  # |row dv| <= row_reach * trust
        accepted = False
        while not accepted and trust > options.min_trust:
            box = np.full(n, trust)
            step = _trust_region_step(
                hess + lm * eye_n, grad, c_matrix, c_low, c_high, row_reach * trust, box,
                options,
            )
            predicted = -(grad @ step + 0.5 * step @ (hess @ step))
            trial_states, trial_torques = rollout(states, torques + step, gains)
            trial_value, trial_residual = evaluate(trial_states, trial_torques)
            ratio = (value - trial_value) / predicted if predicted > 0 else -1.0
            if ratio > 0.0:
                accepted = True
                states, torques, value, residual = (
                    trial_states, trial_torques, trial_value, trial_residual
                )
                if ratio > options.expand_ratio:
                    trust = min(
                        options.trust_growth * trust, options.max_trust_per_torque_limit * limit
                    )
                    lm = max(lm / options.damping_decrease, options.min_damping)
                elif ratio < options.shrink_ratio:
                    trust *= options.trust_shrink
            else:
                trust *= options.reject_shrink
                lm *= options.damping_increase
        history.append(float(np.max(np.abs(residual))))
        # The shift is the multiplier estimate of the method of multipliers (see
        # update_shift_at_stalls).
        stalled = (
            update_shift_at_stalls
            and len(history) > SHIFT_STALL_ITERATIONS
            and iteration - last_update >= SHIFT_STALL_ITERATIONS
            and history[-1] < SHIFT_STALL_LEVEL
            and history[-1] > SHIFT_STALL_RATIO * history[-1 - SHIFT_STALL_ITERATIONS]
        )
        if accepted and (history[-1] < SHIFT_UPDATE_LEVEL or stalled):
            shift += residual
            last_update = iteration
            value, residual = evaluate(states, torques)
        if history[-1] < problem.tolerance:
            break
        if not accepted or float(np.max(np.abs(step))) < options.min_step:
            break
    over = np.maximum(np.abs(states[:3, 1:]) - theta_high[:, None], 0.0)
    converged = bool(
        np.max(np.abs(residual)) < problem.tolerance
        and not np.any(over > options.bound_tolerance)
    )
    return SwingPlan(
        times=h * np.arange(n + 1),
        states=states,
        torques=torques,
        converged=converged,
        iterations=iteration,
        max_defect=float(np.max(np.abs(residual))),
        effort=float(h * torques @ torques),
        solve_time_s=time.perf_counter() - started,
        history=history,
        problem=problem,
        terminal_shift=shift.copy(),
    )


def simulate_open_loop(
    plan: SwingPlan, params: RobotParameters, rtol: float = 1e-10, atol: float = 1e-10
) -> NDArray:
    """Integrate the nonlinear model under the plan's held torques with scipy (DOP853).

    Returns the states at the plan's sample times, shape (6, n + 1): a check of the plan
    independent of its RK4 discretisation.
    """
    from scipy.integrate import solve_ivp

    states = np.empty_like(plan.states)
    states[:, 0] = plan.states[:, 0]
    x = plan.states[:, 0]
    for k, u in enumerate(plan.torques):
        sol = solve_ivp(
            lambda _t, y, u=u: model.state_derivative(y, u, params),
            (plan.times[k], plan.times[k + 1]),
            x,
            method="DOP853",
            rtol=rtol,
            atol=atol,
        )
        x = sol.y[:, -1]
        states[:, k + 1] = x
    return states
