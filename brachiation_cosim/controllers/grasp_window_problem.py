"""The ``grasp_window`` controller's per-sample problem: one swing to the grasp, and its step.

:class:`_SwingProblem` is the optimal-control problem of one swing over the remaining torques
(the cost of part 3 of :mod:`.grasp_window`): the approach segment's weighted output errors
against its reference, the guard before it, the joint bounds, and a new attempt's clearance
and pull to the planned grasp. :meth:`_SwingProblem.step` takes one Gauss-Newton step of it,
one ProxSuite box QP: :meth:`~_SwingProblem.linearise` rolls the torques out with their
Jacobians (:func:`rollout_with_jacobians`) and assembles the QP and the cost there
(:func:`swing_step_qp`; both run as C kernels when available), :meth:`~_SwingProblem.solve`
solves it in a QP of the controller's :class:`QPPool`. The line search :class:`_LineSearch`
iterates that step into a plan (the offline swings, a new attempt's swing), one QP and one
linearisation an iteration.

Around it: the gripper's outputs and their Jacobian (:func:`gripper_outputs`), the
acceleration the approach's reference follows (:func:`approach_acceleration`,
:func:`coast_weight`), the input blocking of the online step (:func:`blocking_matrix`), and the
squared speed of a crossing of the capture height along a rollout, which the closing rule
predicts (:func:`_crossing_speed2`).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
import proxsuite
from numpy.typing import NDArray

from .. import model, native
from ..model import RobotParameters
from ..native import SwingStepQP
from .discrete_model import (
    closed_loop_sensitivities,
    gripper_output_map,
    rk4_step_with_jacobians,
    rollout_with_feedback,
)
from .grasp_window_settings import GraspWindowSettings

__all__ = [
    "QPPool",
    "approach_acceleration",
    "blocking_matrix",
    "coast_weight",
    "gripper_outputs",
    "rollout_with_jacobians",
    "swing_step_qp",
]


def gripper_outputs(x: NDArray, params: RobotParameters) -> tuple[NDArray, NDArray]:
    """The free gripper's (x, y, vx, vy) in the support frame and their Jacobian in the state.

    Parameters
    ----------
    x : ndarray, shape (6,) or (6, k)
        theta1..3 (rad), omega1..3 (rad/s); a batch of k states as columns.
    params : RobotParameters
        The link length ``l`` is used.

    Returns
    -------
    z : ndarray, shape (4,) or (k, 4)
        Position (m) and velocity (m/s) of the gripper relative to the pivot.
    jacobian : ndarray, shape (4, 6) or (k, 4, 6)
        dz/dx.
    """
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    points = np.ascontiguousarray(x.reshape(6, -1))
    # The linearisation of both MPCs (a C kernel): the outputs are its rows times the point
    # plus its offsets.
    jac, offsets = gripper_output_map(points, params)
    z = offsets + np.einsum("kij,jk->ki", jac, points)
    return (z[0], jac[0]) if single else (z, jac)


def approach_acceleration(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> NDArray:
    """The acceleration the gripper cannot escape as it reaches ``gripper_xy``, m/s^2.

    :func:`model.free_gripper_acceleration` gives it for arms at rest, trusted by
    :func:`coast_weight` (the rest value says little near the stretched pose).
    """
    free_x, free_y, weight = _free_and_weight(gripper_xy, params, shoulder_below, capture_speed)
    return np.array([free_x * weight, free_y * weight])


def coast_weight(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> float:
    """How far the gripper coasts to ``gripper_xy``, in [0, 1).

    A gripper slower than ``capture_speed`` leaves the arms at rest only up to rates of
    ``capture_speed / s`` (s the smallest singular value of the arms' Jacobian), whose
    centripetal accelerations, ``l (capture_speed / s)^2``, the torque does not reach either.
    Near the stretched pose s vanishes: the gripper can be slow while the arms turn, and the
    motor regulates its climb. The weight ``|free|^2 / (|free|^2 + centripetal^2)`` of the
    free acceleration ``free`` (:func:`model.free_gripper_acceleration`) says which: ~0.02
    at 2 mm short of 2 l with ``capture_speed`` 0.2 m/s, ~1 at 1.8 l and below, where the
    gripper coasts to the line like a thrown ball.
    """
    return _free_and_weight(gripper_xy, params, shoulder_below, capture_speed)[2]


def _free_and_weight(
    gripper_xy: NDArray, params: RobotParameters, shoulder_below: bool, capture_speed: float
) -> tuple[float, float, float]:
    """The free acceleration at the pose (x, y, m/s^2) and its :func:`coast_weight`."""
    x, y = (float(v) for v in gripper_xy)
    return _free_and_weight_at(x, y, params.l, params.g, bool(shoulder_below),
                               float(capture_speed))


@lru_cache(maxsize=256)
def _free_and_weight_at(
    x: float, y: float, length: float, g: float, shoulder_below: bool, capture_speed: float
) -> tuple[float, float, float]:
    """:func:`_free_and_weight` of plain floats, cached: a plan's line search asks for the
    same pose and model at every step and every cost."""
    params = _ArmModel(length, g)
    theta1, theta3 = model.arm_pose((x, y), params, shoulder_below, nearest=True)
    _, _, free_x, free_y = model.free_acceleration_components(
        theta1, theta1 + theta3, params.g
    )
    # The arms' Jacobian d(gripper)/d(theta1, theta3) = l [n1 + n3, n3], n(phi) = (-sin, cos),
    # and its smallest singular value in closed form (numpy's SVD of a 2x2 costs more than
    # the rest of this function): |det| over the largest, s_max^2 = (S + sqrt(S^2 - 4 det^2))
    # / 2 with S the sum of its squares, free of cancellation near the stretched pose.
    n1x, n1y = -math.sin(theta1), math.cos(theta1)
    n3x, n3y = -math.sin(theta1 + theta3), math.cos(theta1 + theta3)
    l2 = params.l * params.l
    squares = l2 * ((n1x + n3x) ** 2 + (n1y + n3y) ** 2 + n3x**2 + n3y**2)
    det = l2 * (n1x * n3y - n3x * n1y)
    largest = math.sqrt(0.5 * (squares + math.sqrt(max(squares**2 - 4.0 * det**2, 0.0))))
    smallest = abs(det) / largest if largest > 0.0 else 0.0
    if smallest <= 0.0:
        return free_x, free_y, 0.0
    centripetal = params.l * (capture_speed / smallest) ** 2
    size = free_x * free_x + free_y * free_y
    return free_x, free_y, size / (size + centripetal**2)


class _ArmModel(NamedTuple):
    """What :func:`model.arm_pose` and the free acceleration read of a model."""

    l: float  # noqa: E741 - the paper's name
    g: float


@lru_cache(maxsize=1024)
def _block_starts(n: int, free_samples: int, block_samples: int) -> tuple[NDArray, NDArray]:
    """:meth:`_SwingProblem._blocking` (cached over the problems: the horizon shrinks by one
    every sample, so a problem sees each n once, and the swings after the first see the
    same n again). The arrays are read-only."""
    free = min(free_samples, n)
    starts = np.array([*range(free), *range(free, n, block_samples)], dtype=np.intc)
    moves = np.repeat(np.arange(starts.size), np.diff(np.append(starts, n)))
    starts.flags.writeable = False
    moves.flags.writeable = False
    return starts, moves


def blocking_matrix(starts: NDArray, n: int) -> NDArray:
    """The (n, m) 0/1 matrix that maps m block moves to n torques: move c sets the torques
    ``starts[c] .. starts[c + 1] - 1`` (the last one to the end). Read-only, and cached:
    a horizon's blocking is the same in every sample and every swing that has its length,
    and building the matrix costs more than the product it serves."""
    return _blocking_matrix(np.asarray(starts, dtype=np.intc).tobytes(), int(n))


@lru_cache(maxsize=1024)
def _blocking_matrix(starts_bytes: bytes, n: int) -> NDArray:
    starts = np.frombuffer(starts_bytes, dtype=np.intc)
    matrix = np.zeros((n, starts.size))
    ends = np.r_[starts[1:], n]
    for column, (first, last) in enumerate(zip(starts, ends, strict=True)):
        matrix[first:last, column] = 1.0
    matrix.flags.writeable = False
    return matrix


def _crossing_speed2(
    outputs: NDArray, jacobians: NDArray, height: NDArray, k: int, h: float
) -> tuple[float, NDArray]:
    """The squared speed at which the gripper crosses the capture height in the step after
    sample ``k`` of a rollout ((m/s)^2), from its ``outputs`` and their ``jacobians``
    (:func:`gripper_outputs`) and ``height`` above the capture height (m) per sample; and
    the gradient of its vertical part in the state at sample k. Within the step the
    vertical acceleration is taken as constant, so the crossing speed follows from the
    height still to climb."""
    vy = outputs[k, 3]
    accel = (outputs[k + 1, 3] - vy) / h
    vy2 = max(vy * vy - 2.0 * accel * height[k], 0.0)
    # The horizontal speed where the climb reaches the height (linear within the step).
    climb = math.sqrt(vy2)
    tau = (climb - vy) / accel if abs(accel) > 1e-12 else -height[k] / max(vy, 1e-12)
    share = min(max(tau / h, 0.0), 1.0)
    vx = outputs[k, 2] + share * (outputs[k + 1, 2] - outputs[k, 2])
    # d(vy^2 at the crossing) = 2 vy dvy - 2 accel dy at sample k.
    gradient = 2.0 * vy * jacobians[k, 3] - 2.0 * accel * jacobians[k, 1]
    return vx * vx + vy2, gradient


@native.accelerated(native.rollout_with_jacobians)
def rollout_with_jacobians(
    start: NDArray, torques: NDArray, h: float, params: RobotParameters
) -> tuple[NDArray, NDArray, NDArray]:
    """The RK4 rollout from ``start`` (6,) under ``torques`` (n,), N m, each held over its
    step of ``h`` s, and the Jacobians of its steps: states (6, n + 1), ``a`` (n, 6, 6) =
    d x_{k+1}/d x_k and ``b`` (n, 6, 1) = d x_{k+1}/d u_k (rad, rad/s; N m). Runs as the C
    kernel :func:`brachiation_cosim.native.rollout_with_jacobians` (one pass) when
    available."""
    n = torques.size
    states, _ = rollout_with_feedback(
        start, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)), h, math.inf, params
    )
    _, a, b = rk4_step_with_jacobians(states[:, :n], torques, h, params)
    return states, a, b


@native.accelerated(native.swing_step_qp)
def swing_step_qp(
    states: NDArray,
    a_mat: NDArray,
    b_mat: NDArray,
    torques: NDArray,
    params: RobotParameters,
    torque_weights: NDArray,
    damping: float,
    first: int,
    references: NDArray,
    weights: NDArray,
    guard_start: int,
    guard_height: float,
    weight_height: float,
    joint_bound: float,
    starts: NDArray | None,
    trust_region: float,
    tau_max: float,
    clearance_end: int = 0,
    clearance_height: float = 0.0,
    grasp_stage: int | None = None,
    grasp_target: NDArray | None = None,
    grasp_weights: NDArray | None = None,
) -> SwingStepQP:
    """The box QP of one Gauss-Newton step of :class:`_SwingProblem` from its rollout.

    ``minimise 0.5 v' hessian v + gradient' v  s.t.  lower <= v <= upper`` over the moves v
    (the torques' changes: ``du = blocks v``, ``blocks`` the 0/1 matrix of the blocking
    (:func:`blocking_matrix`); ``du = v`` without blocking), the cost
    linearised along the rollout (sensitivities ``S_k = dx_k/du`` from its RK4 Jacobians):
    ``sum_k w_k (u_k + du_k)^2 + damping |du|^2`` plus the approach segment's weighted
    output errors (stages ``first..n``), the guard's heights above ``guard_height`` (stages
    ``guard_start..first-1``) and the joints beyond ``joint_bound`` (stages 1..n), both
    one-sided with ``weight_height``; for a new attempt, its clearance (the heights above
    ``clearance_height`` at stages ``1..clearance_end-1``, one-sided with
    ``weight_height``) and the pull of stage ``grasp_stage`` towards ``grasp_target``
    (weighted per state by ``grasp_weights``; also a first attempt's hand-over). The box
    keeps ``|u + du| <= tau_max`` and ``|du| <= trust_region`` (a block's move: for every
    torque of the block). Runs as the C kernel
    :func:`brachiation_cosim.native.swing_step_qp` when available (the same to rounding).

    Parameters
    ----------
    states : ndarray, shape (6, n + 1)
        The rollout from the current state under ``torques`` (rad, rad/s).
    a_mat, b_mat : ndarray, shapes (n, 6, 6), (n, 6, 1)
        The Jacobians of its steps (:func:`rollout_with_jacobians`).
    torques : ndarray, shape (n,)
        N m.
    params : RobotParameters
        The model.
    torque_weights : ndarray, shape (n,)
        Weights of u_k^2, 1/(N m)^2.
    damping : float
        1/(N m)^2.
    first : int
        The segment's first stage (1..n).
    references : ndarray, shape (n + 1 - first, 4)
        The gripper's (x, y, vx, vy) references there, m and m/s.
    weights : ndarray, shape (4,)
        Their weights, 1/m^2 and (s/m)^2.
    guard_start : int
        The guard's first stage (1..first).
    guard_height : float
        m, relative to the pivot.
    weight_height : float
        1/m^2 (the guard), 1/rad^2 (the joint bounds).
    joint_bound : float
        rad.
    starts : ndarray of int, shape (m,), or None
        The input blocking: the first torque of each block (``_SwingProblem._blocking``),
        None for none.
    trust_region, tau_max : float
        N m.
    clearance_end : int
        The clearance covers stages 1..clearance_end - 1 (none below 2).
    clearance_height : float
        m, relative to the pivot.
    grasp_stage : int or None
        The stage pulled towards ``grasp_target`` (1..n), None for no pull.
    grasp_target, grasp_weights : ndarray, shape (6,)
        rad and rad/s; 1/rad^2 and (s/rad)^2.

    Returns
    -------
    SwingStepQP
        hessian (m, m), gradient, lower, upper (m,), and the cost at the rollout (that of
        :meth:`_SwingProblem.cost`, the damping left out).
    """
    n = torques.size
    cost = float(torque_weights @ torques**2)
    # dx_k/du for every stage (the C kernel of the planner, with no feedback).
    sens, _ = closed_loop_sensitivities(a_mat, b_mat, np.zeros((n, 1, 6)))
    weights_u = torque_weights
    limit = tau_max
    lower = np.maximum(-limit - torques, -trust_region)
    upper = np.minimum(limit - torques, trust_region)
    # Moves blocked or not, the QP is built in the space of its variables: each block of
    # least-squares rows is mapped there before its product (cheaper than forming the
    # n x n Hessian and reducing it).
    blocks = None if starts is None else blocking_matrix(starts, n)
    if blocks is not None:
        # The blocks are disjoint, so a diagonal stays diagonal.
        hessian = np.diag(blocks.T @ (2.0 * (weights_u + damping)))
        gradient = blocks.T @ (2.0 * weights_u * torques)
        # A block's move must keep every torque of the block within its bounds.
        lower = np.maximum.reduceat(lower, starts)
        upper = np.minimum.reduceat(upper, starts)
    else:
        hessian = np.diag(2.0 * (weights_u + damping))
        gradient = 2.0 * weights_u * torques

    def variables(rows: NDArray) -> NDArray:
        return rows if blocks is None else rows @ blocks

    # The segment: every output of every stage, stacked into one least-squares block.
    stages = np.arange(first, n + 1)
    z, jac = gripper_outputs(states[:, stages], params)
    rows = variables(np.matmul(jac, sens[stages]).reshape(-1, n))
    error = (z - references).ravel()
    weights = np.tile(weights, stages.size)
    hessian += 2.0 * rows.T @ (weights[:, None] * rows)
    gradient += 2.0 * rows.T @ (weights * error)
    cost += float(weights @ error**2)
    def height_band(band: NDArray, height: float) -> None:
        """The gripper's heights above ``height`` at the stages ``band``, one-sided."""
        nonlocal hessian, gradient, cost
        if not band.size:
            return
        x = states[:, band]
        excess = params.l * (np.sin(x[0]) + np.sin(x[0] + x[2])) - height
        above = band[excess > 0.0]
        cost += weight_height * float(np.sum(np.maximum(excess, 0.0) ** 2))
        if above.size:
            _, jac_band = gripper_outputs(states[:, above], params)
            rows = variables(np.matmul(jac_band[:, 1:2, :], sens[above])[:, 0, :])
            hessian += 2.0 * weight_height * rows.T @ rows
            gradient += 2.0 * weight_height * rows.T @ excess[excess > 0.0]

    # The guard before it: the heights above the guard height only (one-sided).
    height_band(np.arange(guard_start, first), guard_height)
    # The joint bounds (eq. 23) on every stage, one-sided: the start pose lies on the
    # holding arm's.
    beyond = np.maximum(np.abs(states[:3, 1:]) - joint_bound, 0.0)
    joints, stages_b = np.nonzero(beyond > 0.0)
    if joints.size:
        signs = np.sign(states[joints, stages_b + 1])
        rows = variables(signs[:, None] * sens[stages_b + 1, joints, :])
        hessian += 2.0 * weight_height * rows.T @ rows
        gradient += 2.0 * weight_height * rows.T @ beyond[joints, stages_b]
        cost += weight_height * float(np.sum(beyond**2))
    # A new attempt's clearance, one-sided as the guard.
    height_band(np.arange(1, min(clearance_end, n + 1)), clearance_height)
    # The pull to a planned grasp state.
    if grasp_stage is not None:
        rows = variables(sens[grasp_stage])
        pull_error = states[:, grasp_stage] - grasp_target
        hessian += 2.0 * rows.T @ (grasp_weights[:, None] * rows)
        gradient += 2.0 * rows.T @ (grasp_weights * pull_error)
        cost += float(pull_error @ (grasp_weights * pull_error))
    return SwingStepQP(hessian, gradient, lower, upper, cost)


class QPPool:
    """ProxSuite box QPs kept for reuse by the swing problems of one controller.

    A problem takes a QP of each size it meets from the pool and initialises it afresh
    (:meth:`_SwingProblem.solve`: the same solution as a new QP's, to rounding), and hands
    them back when the controller replaces it (:meth:`_SwingProblem.release`). Without the
    pool, the ~20 QPs of a swing were freed in the sample after its grasp (~0.2 ms there),
    and made again one by one in the next swing.
    """

    def __init__(self) -> None:
        self._free: dict[tuple[int, bool], list[Any]] = {}

    def acquire(self, size: int, retry: bool, settings: GraspWindowSettings) -> Any:
        """A QP of ``size`` variables with the settings of an online step (``retry``: of a
        new attempt's plan), not initialised for any problem."""
        free = self._free.get((size, retry))
        if free:
            return free.pop()
        qp = proxsuite.proxqp.dense.QP(size, 0, 0, True)
        qp.settings.eps_abs = settings.qp_eps_abs
        qp.settings.max_iter = settings.retry_qp_max_iter if retry else settings.qp_max_iter
        if retry:
            qp.settings.max_iter_in = settings.retry_qp_max_iter_in
        qp.settings.verbose = False
        return qp

    def release(self, qps: dict[int, Any], retry: bool) -> None:
        """Take back a problem's QPs (size -> QP)."""
        for size, qp in qps.items():
            self._free.setdefault((size, retry), []).append(qp)


class _Linearisation(NamedTuple):
    """A swing's torques, linearised along their rollout (:meth:`_SwingProblem.linearise`)."""

    torques: NDArray
    qp: SwingStepQP
    starts: NDArray | None  # the blocking's first torque of each move (None: unblocked)
    moves: NDArray | None  # the move of each torque


#: Relative weights of the angles (per rad^2) and rates (per (rad/s)^2) in a new attempt's
#: pull towards the offline plan's grasp state (``retry_grasp_weight``).
_GRASP_STATE_SCALE = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])


class _SwingProblem:
    """The optimal-control problem of one swing, and its Gauss-Newton step (one QP)."""

    def __init__(
        self,
        settings: GraspWindowSettings,
        params: RobotParameters,
        target_x: float,
        pivot_height: float = 0.0,
        guard_from_start: bool = False,
        grasp_state: tuple[int, NDArray] | None = None,
        pool: QPPool | None = None,
    ):
        self.settings = settings
        # Where its QPs come from (its own if None).
        self._pool = QPPool() if pool is None else pool
        # A swing that starts below the line (a new attempt) is kept below it throughout; the
        # first swing starts with the released gripper on the line.
        self.guard_from_start = guard_from_start
        # (samples before the end, state): the state the swing is to grasp in.
        self.grasp_state = grasp_state
        weight = settings.retry_grasp_weight if guard_from_start else settings.handover_weight
        self._grasp_weights = weight * _GRASP_STATE_SCALE
        self.params = params
        s = settings
        # Heights are relative to the pivot. It lies on the line at the start; after a grasp
        # it is where the gripper was captured, capture_tolerance below the line.
        self.capture_height = -s.capture_tolerance - pivot_height
        self.target = np.array([target_x - s.target_offset, 0.0, 0.0, s.approach_speed])
        # Where the approach's reference crosses the capture height (x, y), m.
        self._crossing = (float(self.target[0]), float(self.capture_height))
        self.weights = np.array([
            s.weight_horizontal, s.weight_height, s.weight_horizontal_speed,
            s.weight_vertical_speed,
        ])
        self.guard_height = self.capture_height - s.guard_margin
        self.joint_bound = math.pi - (s.retry_joint_margin if guard_from_start else s.joint_margin)
        self._qps: dict[int, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without its ProxSuite QPs and their pool (a planner process's copy of the
        problem makes its own: :mod:`.replan_worker`)."""
        state = dict(self.__dict__)
        state["_qps"], state["_pool"] = {}, None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._pool = QPPool()

    def _blocking(self, n: int) -> tuple[NDArray, NDArray]:
        """The first torque of each of the m block moves of n torques (the first
        ``free_samples`` one each, the rest in blocks of ``block_samples``, the last one
        shorter), and the move of each torque: shapes (m,) and (n,), int."""
        return _block_starts(n, self.settings.free_samples, self.settings.block_samples)

    def _clearance_end(self, first: int) -> int:
        """The stages of a new attempt's swing that keep ``retry_clearance`` run from 1 to
        this one, exclusive: ``guard_samples`` before the segment (1, none, for a first
        swing)."""
        if not self.guard_from_start or self.settings.retry_clearance <= 0.0:
            return 1
        return max(first - self.settings.guard_samples, 1)

    def _clearance_stages(self, first: int) -> NDArray:
        """The stages of a new attempt's swing that keep ``retry_clearance``."""
        return np.arange(1, self._clearance_end(first))

    def _heights(self, states: NDArray, stages: NDArray | slice) -> NDArray:
        """The gripper's height above the pivot at ``stages`` of a rollout, m: the y of
        :func:`model.gripper_position` in the form the QP kernel uses, without the rest of
        the kinematics (several times cheaper on a long horizon)."""
        theta1 = states[0, stages]
        return self.params.l * (np.sin(theta1) + np.sin(theta1 + states[2, stages]))

    def _clearance_excess(self, states: NDArray, stages: NDArray) -> NDArray:
        """How far the gripper rises above the clearance height at ``stages``, m (0 below)."""
        heights = self._heights(states, stages)
        depth = self.guard_height - self.settings.retry_clearance
        return np.maximum(heights - depth, 0.0)

    def _guard_start(self, first: int) -> int:
        """The guard's first stage, before the segment's ``first``."""
        if self.guard_from_start:
            return 1
        return max(first - self.settings.guard_samples, 1)

    def _joint_excess(self, theta: NDArray, bound: float | None = None) -> NDArray:
        """How far each joint is beyond +-bound (default :attr:`joint_bound`), rad (0
        inside), shape (3, k)."""
        bound = self.joint_bound if bound is None else bound
        return np.maximum(np.abs(theta) - bound, 0.0)

    def _torque_weights(self, states: NDArray, n: int) -> NDArray:
        """Per-sample weights of u^2: ``torque_weight`` plus ``power_weight`` times the body
        joint's rate squared along the rollout (the motor's power (u omega2)^2, its rate
        held fixed in the Gauss-Newton step)."""
        s = self.settings
        rate = states[4, :n]
        return s.torque_weight + s.power_weight * rate * rate

    def _references(self, n: int, stages: NDArray, states: NDArray) -> NDArray:
        """The segment's references at ``stages`` of a horizon of n samples, shape (k, 4).

        The gripper crosses the capture height at ``approach_speed`` straight up,
        ``approach_overshoot / approach_speed`` before the end, and follows the acceleration
        that no torque can change at the grasp pose (:func:`approach_acceleration`; the pose
        on the side of the line where the rollout ends with its shoulder).
        """
        s = self.settings
        lead = s.approach_overshoot / s.approach_speed
        free_x, free_y, weight = _free_and_weight(
            self._crossing, self.params, math.sin(states[0, -1]) < 0.0, s.capture_speed
        )
        free_x, free_y = free_x * weight, free_y * weight
        # Column by column (this runs every sample, on arrays of a dozen elements, where
        # numpy's broadcasting of small arrays costs more than the arithmetic).
        tau = (stages - n) * s.sample_time + lead
        tau2 = tau * tau
        refs = np.empty((stages.size, 4))
        refs[:, 0] = self._crossing[0] + 0.5 * (tau2 * free_x)
        refs[:, 1] = (self._crossing[1] + tau * s.approach_speed) + 0.5 * (tau2 * free_y)
        refs[:, 2] = tau * free_x
        refs[:, 3] = s.approach_speed + tau * free_y
        return refs

    def rollout(self, x0: NDArray, torques: NDArray) -> NDArray:
        n = torques.size
        states, _ = rollout_with_feedback(
            x0, np.zeros((6, n + 1)), torques, np.zeros((n, 1, 6)),
            self.settings.sample_time, math.inf, self.params,
        )
        return states

    def cost(self, x0: NDArray, torques: NDArray, states: NDArray | None = None) -> float:
        """The swing's cost under ``torques`` from ``x0`` (``states``: their rollout, if at
        hand, :meth:`rollout`)."""
        if states is None:
            states = self.rollout(x0, torques)
        total = float(self._torque_weights(states, torques.size) @ torques**2)
        n = torques.size
        first = max(n - self.settings.approach_samples, 1)
        stages = np.arange(first, n + 1)
        z, _ = gripper_outputs(states[:, stages], self.params)
        total += float(np.sum(self.weights * (z - self._references(n, stages, states)) ** 2))
        guard = self._guard_start(first)
        heights = self._heights(states, slice(guard, first))
        excess = np.maximum(heights - self.guard_height, 0.0)
        total += self.settings.weight_height * float(excess @ excess)
        clear = self._clearance_excess(states, self._clearance_stages(first))
        total += self.settings.weight_height * float(clear @ clear)
        stage = self._grasp_stage(n)
        if stage is not None:
            error = states[:, stage] - self.grasp_state[1]
            total += float(error @ (self._grasp_weights * error))
        beyond = self._joint_excess(states[:3, 1:])
        return total + self.settings.weight_height * float(np.sum(beyond**2))

    def step(
        self,
        x0: NDArray,
        torques: NDArray,
        damping: float,
        trust_region: float,
        blocked: bool = False,
    ) -> NDArray:
        """One Gauss-Newton step from ``torques``: the new torques (the QP's solution).

        ``blocked``: the step moves the torques beyond the first ``free_samples`` in blocks
        of ``block_samples`` (input blocking: ~40 QP variables for 100 torques).
        """
        return self.solve(self.linearise(x0, torques, trust_region, blocked), damping)

    def linearise(
        self,
        x0: NDArray,
        torques: NDArray,
        trust_region: float,
        blocked: bool = False,
    ) -> _Linearisation:
        """The rollout from ``x0`` under ``torques``, linearised: the QP of a step from there
        (without damping: :meth:`solve` adds it) and the cost there (:meth:`cost`, to
        rounding)."""
        s = self.settings
        n = torques.size
        states, a, b = rollout_with_jacobians(x0, torques, s.sample_time, self.params)
        first = max(n - s.approach_samples, 1)
        start = self._guard_start(first)  # the first stage that carries a cost
        stages = np.arange(first, n + 1)
        starts, moves = self._blocking(n) if blocked else (None, None)
        grasp = self._grasp_stage(n)
        qp = swing_step_qp(
            states, a, b, torques, self.params, self._torque_weights(states, n),
            0.0, first, self._references(n, stages, states), self.weights, start,
            self.guard_height, s.weight_height, self.joint_bound, starts,
            trust_region, self.params.tau_max,
            self._clearance_end(first), self.guard_height - s.retry_clearance,
            grasp, None if grasp is None else self.grasp_state[1], self._grasp_weights,
        )
        return _Linearisation(torques, qp, starts, moves)

    def solve(self, point: _Linearisation, damping: float = 0.0) -> NDArray:
        """The torques of the step from a linearised ``point`` with Levenberg-Marquardt
        ``damping`` (1/(N m)^2 per torque, so a block's move gets it once per torque of the
        block)."""
        s = self.settings
        hessian, gradient, lower, upper, _ = point.qp
        m = gradient.size
        if damping:
            sizes = (np.ones(m) if point.starts is None
                     else np.diff(np.append(point.starts, point.torques.size)))
            hessian = hessian + np.diag(2.0 * damping * sizes)
        qp = self._qps.get(m)
        if qp is None:
            # The first QP of this size for this problem: initialised (and equilibrated)
            # on its own matrices; later ones of the size are updates of it.
            qp = self._pool.acquire(m, self.guard_from_start, s)
            qp.init(hessian, gradient, None, None, None, None, None, lower, upper)
            self._qps[m] = qp
        else:
            qp.update(H=hessian, g=gradient, l_box=lower, u_box=upper)
        qp.solve()
        change = np.asarray(qp.results.x, dtype=float)
        if point.moves is not None:
            change = change[point.moves]  # blocks @ change: each torque takes its block's move
        limit = self.params.tau_max
        return np.minimum(np.maximum(point.torques + change, -limit), limit)  # np.clip, cheaper

    def release(self) -> None:
        """Hand the QPs back to the pool: the problem is done with (a later step would
        take new ones)."""
        self._pool.release(self._qps, self.guard_from_start)
        self._qps = {}

    def _grasp_stage(self, n: int) -> int | None:
        """The stage of a horizon of n torques that the pull to the planned grasp acts on
        (:attr:`GraspWindowSettings.retry_grasp_weight`), or None: none is set, or that stage
        has passed (after the planned end the horizon floats shorter than the grasp's lead)."""
        if self.grasp_state is None or n - self.grasp_state[0] < 1:
            return None
        return n - self.grasp_state[0]

    def plan(
        self, x0: NDArray, torques: NDArray, iterations: int, damping: float = 1.0
    ) -> tuple[NDArray, float]:
        """Line-searched Gauss-Newton iterations (Levenberg-Marquardt on the damping)."""
        search = _LineSearch(self, x0, torques, damping)
        for _ in range(iterations):
            if not search.iterate():
                break
        return search.torques, search.best


class _LineSearch:
    """Levenberg-Marquardt on the damping of :meth:`_SwingProblem.step`, one iteration at a
    time: a step is kept if it lowers the cost (the damping then falls), else the damping
    rises (``line_search_factor``); it ends when the damping exceeds
    ``line_search_damping_max``.

    Each iteration solves one QP and linearises its candidate once: the linearisation gives
    the candidate's cost, and, once the candidate is kept, the next QP (a candidate turned
    down leaves the QP of the point it came from, solved again with more damping). Rolling
    the candidate out for its cost and then again for its QP would cost a third more.
    """

    def __init__(
        self, problem: _SwingProblem, x0: NDArray, torques: NDArray, damping: float = 1.0,
        blocked: bool = False,
    ) -> None:
        self.problem, self.x0, self.blocked = problem, x0, blocked
        self.damping = damping
        self._point = problem.linearise(x0, np.array(torques, dtype=float), math.inf, blocked)

    @property
    def torques(self) -> NDArray:
        """The best torques so far, N m."""
        return self._point.torques

    @property
    def best(self) -> float:
        """Their cost."""
        return self._point.qp.cost

    def iterate(self) -> bool:
        """One iteration; False once the search has ended."""
        s = self.problem.settings
        if self.damping > s.line_search_damping_max:
            return False
        candidate = self.problem.linearise(
            self.x0, self.problem.solve(self._point, self.damping), math.inf, self.blocked
        )
        if candidate.qp.cost < self.best:
            self._point = candidate
            self.damping = max(self.damping / s.line_search_factor, s.line_search_damping_min)
        else:
            self.damping *= s.line_search_factor**2
        return self.damping <= s.line_search_damping_max
