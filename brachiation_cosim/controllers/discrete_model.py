"""The controllers' discrete-time model: RK4 steps of the nonlinear model and their exact
Jacobians, rollouts under feedback, and the linear-quadratic recursions along them.

One classical RK4 step of the sample time per sample, the torque held (what a
zero-order-hold plant does, up to RK4's error), is the model the swing planner
(:mod:`.swing_planner`) plans with, the ``tuned`` and ``grasp_window`` controllers predict
with, the joint estimator (:mod:`.estimation`) propagates, and the capture-limit analysis
rolls out. Along a rollout: the time-varying LQR gains (:func:`lqr_recursion`), the
sensitivities of a rollout under those gains to its feedforward
(:func:`closed_loop_sensitivities`), and the gripper's outputs linearised at its states
(:func:`gripper_output_map`); and :func:`unwrap_to`, the representation of the angles that
the controllers and the planner track in across the FMU's wrapping at a grasp. The functions
decorated with :func:`brachiation_cosim.native.accelerated` run as C kernels when they are
available (the same results to rounding; the numpy code is their reference).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import model, native
from ..generated import robot_equations as eq
from ..model import RobotParameters

__all__ = [
    "rk4_step",
    "rk4_step_with_jacobians",
    "rk4_step_per_parameters",
    "rollout_with_feedback",
    "lqr_recursion",
    "closed_loop_sensitivities",
    "gripper_output_map",
    "unwrap_to",
]


def rk4_step(x: ArrayLike, u: ArrayLike, h: float, params: RobotParameters) -> NDArray:
    """One classical Runge-Kutta 4 step of the nonlinear model, torque held, (6,) or (6, n)."""
    x = np.asarray(x, dtype=float)
    k1 = model.state_derivative(x, u, params)
    k2 = model.state_derivative(x + 0.5 * h * k1, u, params)
    k3 = model.state_derivative(x + 0.5 * h * k2, u, params)
    k4 = model.state_derivative(x + h * k3, u, params)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@native.accelerated(native.rk4_step_with_jacobians)
def rk4_step_with_jacobians(
    x: NDArray, u: NDArray, h: float, params: RobotParameters
) -> tuple[NDArray, NDArray, NDArray]:
    """RK4 step of a batch and its exact Jacobians.

    Runs as the C kernel :func:`brachiation_cosim.native.rk4_step_with_jacobians` when
    available (the same to rounding).

    Parameters
    ----------
    x : ndarray, shape (6, n)
        States.
    u : ndarray, shape (n,)
        Torques, N m.
    h : float
        Step, s.
    params : RobotParameters
        Model parameters.

    Returns
    -------
    x_next : ndarray, shape (6, n)
    a : ndarray, shape (n, 6, 6)
        d x_next / d x.
    b : ndarray, shape (n, 6, 1)
        d x_next / d u.
    """
    n = x.shape[1]
    eye = np.broadcast_to(np.eye(6), (n, 6, 6))
    stages = []
    dstage_dx = []
    dstage_du = []
    point = x
    for coeff in (0.0, 0.5, 0.5, 1.0):
        if coeff:
            point = x + coeff * h * stages[-1]
            dpoint_dx = eye + coeff * h * dstage_dx[-1]
            dpoint_du = coeff * h * dstage_du[-1]
        else:
            dpoint_dx = eye
            dpoint_du = np.zeros((n, 6, 1))
        f, f_x, f_u = model.linearize(point, u, params)
        stages.append(f.T)
        dstage_dx.append(f_x @ dpoint_dx)
        dstage_du.append(f_x @ dpoint_du + f_u)
    weights = (1.0, 2.0, 2.0, 1.0)
    x_next = x + (h / 6.0) * sum(w * s for w, s in zip(weights, stages, strict=True))
    a = eye + (h / 6.0) * sum(w * s for w, s in zip(weights, dstage_dx, strict=True))
    b = (h / 6.0) * sum(w * s for w, s in zip(weights, dstage_du, strict=True))
    return x_next, a, b


@native.accelerated(native.rk4_step_per_parameters)
def rk4_step_per_parameters(x: ArrayLike, u: float, h: float, physical: ArrayLike) -> NDArray:
    """One RK4 step of the state ``x`` (6,) under the torque ``u`` (N m, held) for each row
    of ``physical`` ((k, 8), the order of ``RobotParameters.physical``), shape (6, k).

    The joint estimator's sensitivities to the parameters, by differences, in one call.
    """
    sets = np.atleast_2d(np.asarray(physical, dtype=float))
    steps = [
        rk4_step(
            x, u, h,
            RobotParameters().with_estimate(
                **dict(zip(model.PHYSICAL_NAMES, row.tolist(), strict=True))
            ),
        )
        for row in sets
    ]
    return np.column_stack(steps) if steps else np.empty((6, 0))


@native.accelerated(native.rollout_with_feedback)
def rollout_with_feedback(
    start: NDArray,
    nominal: NDArray,
    torques: NDArray,
    gains: NDArray,
    h: float,
    limit: float,
    params: RobotParameters,
) -> tuple[NDArray, NDArray]:
    """RK4 rollout under ``u_k = clip(torques_k + gains_k (x_k - nominal_k), +-limit)``.

    The planner's rollout (see :func:`.swing_planner.plan_swing`): from ``start`` (6,), one
    RK4 step of the model per sample with ``u_k`` held; ``nominal`` (6, n + 1) is the trajectory the
    feedback ``gains`` (n, 1, 6; N m/rad, N m s/rad) acts around, ``torques`` (n,) the
    feedforward, N m. Returns the states (6, n + 1) and the applied torques (n,). Runs as
    the C kernel :func:`brachiation_cosim.native.rollout_with_feedback` when available.
    """
    n = torques.size
    states = np.empty((6, n + 1))
    applied = np.empty(n)
    states[:, 0] = start
    x = start
    for k in range(n):
        u = torques[k] + float(gains[k, 0] @ (x - nominal[:, k]))
        u = min(max(u, -limit), limit)
        applied[k] = u
        x = rk4_step(x, u, h, params)
        states[:, k + 1] = x
    return states, applied


@native.accelerated(native.lqr_recursion)
def lqr_recursion(
    a_mat: NDArray, b_mat: NDArray, q: NDArray, r: float, p_end: NDArray
) -> tuple[NDArray, NDArray]:
    """Time-varying single-input LQR by the backward Riccati recursion.

    For ``x_{k+1} = a_k x_k + b_k u_k`` (a_mat (n, 6, 6), b_mat (n, 6, 1)), stage cost
    ``x' q x + r u^2`` and terminal cost ``x' p_end x``: returns the gains ``u_k = K_k x_k``
    (n, 1, 6) and the cost-to-go matrices P_0..P_n (n + 1, 6, 6). Runs as the C kernel
    :func:`brachiation_cosim.native.lqr_recursion` when available.
    """
    n = a_mat.shape[0]
    gains = np.empty((n, 1, 6))
    costs = np.empty((n + 1, 6, 6))
    costs[n] = p_end
    for k in range(n - 1, -1, -1):
        a, b, p = a_mat[k], b_mat[k], costs[k + 1]
        pb = p @ b
        gain = -np.linalg.solve(r + b.T @ pb, pb.T @ a)
        gains[k] = gain
        a_cl = a + b @ gain
        cost = q + gain.T * r @ gain + a_cl.T @ p @ a_cl
        costs[k] = 0.5 * (cost + cost.T)
    return gains, costs


@native.accelerated(native.closed_loop_sensitivities)
def closed_loop_sensitivities(
    a_mat: NDArray, b_mat: NDArray, gains: NDArray
) -> tuple[NDArray, NDArray]:
    """Sensitivities to dv of a rollout under ``u_k = U_k + dv_k + K_k (x_k - xbar_k)``.

    With the RK4 Jacobians a_mat (n, 6, 6), b_mat (n, 6, 1) along the rollout and the gains
    (n, 1, 6): ``dx_k = S_k dv`` and ``du_k = du[k] @ dv`` to first order, ``S_0 = 0``.
    Returns ``sens`` (n + 1, 6, n) and ``du`` (n, n). Runs as the C kernel
    :func:`brachiation_cosim.native.closed_loop_sensitivities` when available.
    """
    n = a_mat.shape[0]
    sens = np.zeros((n + 1, 6, n))
    du = np.zeros((n, n))
    for k in range(n):
        du[k] = gains[k, 0] @ sens[k]
        du[k, k] += 1.0
        sens[k + 1] = a_mat[k] @ sens[k] + b_mat[k] * du[k][None, :]
    return sens, du


@native.accelerated(native.gripper_output_map)
def gripper_output_map(points: NDArray, params: RobotParameters) -> tuple[NDArray, NDArray]:
    """The gripper's outputs (position, velocity) linearised at states (both MPCs).

    At each point (points (6, N): rad, rad/s), with the gripper Jacobian J: ``rows`` (N, 4, 6)
    ``= [[J, 0], [d(J omega)/d(theta), J]]`` and ``offsets`` (N, 4) ``= (position, J omega) -
    rows x``, so that (x, y, vx, vy) ~ rows x + offsets near the point (m, m/s). Runs as the C
    kernel :func:`brachiation_cosim.native.gripper_output_map` when available.
    """
    n = points.shape[1]
    jac = np.moveaxis(model.gripper_jacobian(points[:3], params), -1, 0)  # (N, 2, 3)
    hess = eq.gripper_position_hessian(params.physical, points[:3]).reshape(2, 3, 3, n)
    rows = np.zeros((n, 4, 6))
    rows[:, :2, :3] = jac
    rows[:, 2:, :3] = np.moveaxis(np.einsum("ikjl,kl->ijl", hess, points[3:]), -1, 0)
    rows[:, 2:, 3:] = jac
    position = model.gripper_position(points[:3], params).T
    velocity = np.einsum("kij,jk->ki", jac, points[3:])
    offsets = np.empty((n, 4))
    offsets[:, :2] = position - np.einsum("kij,jk->ki", rows[:, :2], points)
    offsets[:, 2:] = velocity - np.einsum("kij,jk->ki", rows[:, 2:], points)
    return rows, offsets


def unwrap_to(state: ArrayLike, reference: ArrayLike) -> NDArray:
    """The state with its angles shifted by multiples of 2 pi to lie nearest the reference's.

    The relabelling at a grasp wraps the angles (see
    :func:`brachiation_cosim.model.grasp_transition`); the controller and the planner work
    with continuous angles, so they take the representation nearest to the planned one (the
    physical configuration is the same).
    """
    state = np.array(state, dtype=float)
    reference = np.asarray(reference, dtype=float)
    state[:3] = reference[:3] + (state[:3] - reference[:3] + np.pi) % (2 * np.pi) - np.pi
    return state
