"""The kernels' Python side: argument checks and the ctypes calls.

Compiled C kernels of the controller's and the planner's numpy hot spots, loaded with ctypes.

The tuned controller and the swing planner call numpy on arrays of a few elements, many
times per sample: their time goes into call overhead, not arithmetic. The functions here
compute the same results in C (``prediction.c`` and ``mpc.c`` next to this file, sharing
``kernels.h``, on top of the generated equations ``fmu/generated/robot_equations.{c,h}``), so
that callers can swap them in and keep the numpy code as the fallback:

* :func:`prediction_model`: the second-order discretised LTV prediction model of
  :meth:`brachiation_cosim.controllers.tuned.TunedController.compute`;
* :func:`rk4_step_with_jacobians`:
  :func:`brachiation_cosim.controllers.discrete_model.rk4_step_with_jacobians`;
* :func:`rk4_step_per_parameters`: one RK4 step of a state under many parameter sets,
  :func:`brachiation_cosim.controllers.discrete_model.rk4_step_per_parameters` (the joint
  estimator's parameter sensitivities);
* :func:`rollout_with_feedback`: the closed-loop RK4 rollout of
  :func:`brachiation_cosim.controllers.discrete_model.rollout_with_feedback` (the rollouts
  of :func:`brachiation_cosim.controllers.swing_planner.plan_swing`);
* :func:`condensed_qp`: the whole QP that
  :meth:`brachiation_cosim.controllers.lmpc_core.LinearTimeVaryingMPC.solve` hands to
  ProxSuite, :func:`brachiation_cosim.controllers.lmpc_core.condensed_qp` (``mpc.c``; by
  the backward recursion of the cost-to-go, see its notes);
* :func:`gripper_output_map`: the linearised gripper outputs of both MPCs,
  :func:`brachiation_cosim.controllers.discrete_model.gripper_output_map` (``mpc.c``);
* :func:`lqr_recursion`: the single-input Riccati recursion of
  :func:`brachiation_cosim.controllers.discrete_model.lqr_recursion` (the planner's rollout
  feedback and the tuned controller's tracking LQR);
* :func:`closed_loop_sensitivities`: the planner's closed-loop sensitivities,
  :func:`brachiation_cosim.controllers.discrete_model.closed_loop_sensitivities`;
* :func:`rollout_with_jacobians`: an RK4 rollout and the Jacobians of its steps in one
  pass, :func:`brachiation_cosim.controllers.grasp_window_problem.rollout_with_jacobians`;
* :func:`swing_step_qp`: the whole QP of one Gauss-Newton step of the grasp-window
  controller from such a rollout (sensitivities, the approach, guard and joint-bound rows,
  a new attempt's clearance, the pull to a planned grasp, input blocking),
  :func:`brachiation_cosim.controllers.grasp_window_problem.swing_step_qp` (``mpc.c``);
* :func:`joint_update`: one prediction and correction of the joint estimator's extended
  Kalman filter (13 states), ``brachiation_cosim.controllers.estimation._joint_update``;
* :func:`through_grasp`, :func:`through_grasp_many`: the state through a sample with a grasp
  (RK4, the impact, RK4), of one case and of several,
  ``brachiation_cosim.controllers.estimation._through_grasp`` and ``_through_grasp_many``;
* :func:`joint_through_grasp`: the joint estimator's whole step through a grasp (the
  capture time's search, the Jacobian, the arms' roles swapped, the correction),
  ``brachiation_cosim.controllers.estimation._joint_through_grasp``.

The results agree with numpy's to rounding: the C code follows numpy's evaluation order
term by term, but its sums of products cannot follow BLAS's (largest deviation measured
2.5e-15 of the largest magnitude; ``tests/test_native.py``). A rollout without feedback
(zero gains, no bound) reproduces numpy's bit for bit here, and so do the states of
:func:`rollout_with_jacobians`. The exceptions are :func:`condensed_qp`, which condenses by
another algorithm (see its notes; the same QP to rounding, 2e-15 of the largest magnitude
measured), and :func:`swing_step_qp`, which sums the sensitivities of a block of torques
along the recursion rather than after it (its Hessian within 7e-15 of the largest
magnitude; its gradient, near a converged plan a small difference of larger terms, within
1.2e-15 of a bound on those terms, measured along closed-loop runs at 2 l and 1.8 l).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .loader import _load

if TYPE_CHECKING:
    from ..model import RobotParameters

class QPSample(NamedTuple):
    """One sample's data of a :class:`CondensedQP`, stacked per stage (N stages, n states,
    m inputs, p outputs, b bounded outputs), as :meth:`CondensedQP.load` copies it.

    Attributes
    ----------
    x0 : ndarray, shape (n,)
        Current state.
    A, B, c : ndarray, shapes (N, n, n), (N, n, m), (N, n)
        Prediction model ``x_{k+1} = A_k x_k + B_k u_k + c_k``, stages 0..N-1.
    C, d, r, Q : ndarray, shapes (N, p, n), (N, p), (N, p), (N, p, p)
        Output map ``y_k = C_k x_k + d_k``, reference and weights, stages 1..N.
    R, u_ref : ndarray, shapes (N, m, m), (N, m)
        Input weights and reference, stages 0..N-1.
    y_min, y_max : ndarray, shape (N, b)
        Bounds of the bounded outputs, stages 1..N.
    """

    x0: NDArray[np.float64]
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    c: NDArray[np.float64]
    C: NDArray[np.float64]
    d: NDArray[np.float64]
    r: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    u_ref: NDArray[np.float64]
    y_min: NDArray[np.float64]
    y_max: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class CondensedQP:
    """The condensed QP of an LTV-MPC: its fixed structure, the last sample's data and the
    QP's buffers, all allocated once and rewritten in place by :func:`condensed_qp`.

    For N stages, n states, m inputs, p outputs and the control horizon Nu (the QP's
    variables are V = (v_0..v_{Nu-1}), nv = Nu m; inputs u_k, k >= Nu, repeat v_{Nu-1}):
    ``minimise 0.5 V' hessian V + gradient' V  s.t.  lower <= constraints V <= upper``.
    The structure is checked once, here; a sample's data is copied into :attr:`sample` (so
    that the kernels' pointers are made once too: their cost per call exceeded the
    arithmetic's, measured).

    Parameters
    ----------
    n_state, n_input, n_output, horizon : int
        n, m, p, N (>= 1).
    control_horizon : int
        Nu, 1 <= Nu <= N.
    u_min, u_max : array_like, shape (m,)
        Input bounds of every stage.
    state_index : sequence of int
        Bounded state components (rows at stages 1..N).
    x_min, x_max : array_like, shape (len(state_index),)
        Their bounds (+-inf allowed).
    output_index : sequence of int
        Bounded outputs (rows at stages 1..N; their bounds are part of each sample).

    Attributes
    ----------
    sample : QPSample
        The data of the last sample (see :meth:`load`).
    x_free : ndarray, shape (N + 1, n)
        Free response x_0..x_N (all inputs zero), the state's units.
    gamma : ndarray, shape (N + 1, n, N m)
        ``x_k = x_free_k + gamma_k U`` with ``U = (u_0..u_{N-1})``, all N inputs stacked.
    hessian : ndarray, shape (nv, nv)
        Symmetric.
    gradient : ndarray, shape (nv,)
    constraints : ndarray, shape (n_rows, nv)
        ``n_rows = nv + N (len(state_index) + len(output_index))``: the identity (input
        bounds), the bounded states of stages 1..N, then the bounded outputs of stages 1..N.
    lower, upper : ndarray, shape (n_rows,)
        Their bounds (+-inf for a lifted row).
    row_present : ndarray, shape (n_rows,)
        1.0 for a nonzero row of ``constraints``, 0.0 for a zero one (which rows the sample
        has: the solver's preconditioner is recomputed when that changes).
    """

    n_state: int
    n_input: int
    n_output: int
    horizon: int
    control_horizon: int
    u_min: NDArray[np.float64]
    u_max: NDArray[np.float64]
    state_index: NDArray[np.intc]
    x_min: NDArray[np.float64]
    x_max: NDArray[np.float64]
    output_index: NDArray[np.intc]
    sample: QPSample = field(init=False, repr=False)
    x_free: NDArray[np.float64] = field(init=False, repr=False)
    gamma: NDArray[np.float64] = field(init=False, repr=False)
    hessian: NDArray[np.float64] = field(init=False, repr=False)
    gradient: NDArray[np.float64] = field(init=False, repr=False)
    constraints: NDArray[np.float64] = field(init=False, repr=False)
    lower: NDArray[np.float64] = field(init=False, repr=False)
    upper: NDArray[np.float64] = field(init=False, repr=False)
    row_present: NDArray[np.float64] = field(init=False, repr=False)
    #: the kernels' arguments (ctypes pointers to the arrays above, which the frozen
    #: instance keeps alive and never rebinds)
    _qp_arguments: tuple = field(init=False, repr=False)
    _solution_arguments: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        for name in ("n_state", "n_input", "n_output", "horizon"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
            put(name, int(getattr(self, name)))
        n, m, p, N = self.n_state, self.n_input, self.n_output, self.horizon
        if not 1 <= int(self.control_horizon) <= N:
            raise ValueError(f"control_horizon must be in 1..{N}, got {self.control_horizon}")
        put("control_horizon", int(self.control_horizon))
        # Copies: the kernel's pointers must keep seeing these values.
        for name in ("u_min", "u_max"):
            put(name, _array(getattr(self, name), name).copy())
            _check(getattr(self, name), name, (m,), f"(m,) = ({m},)")
        put("state_index", _indices(self.state_index, n, "state_index"))
        for name in ("x_min", "x_max"):
            put(name, _array(getattr(self, name), name).copy())
            _check(getattr(self, name), name, self.state_index.shape, "(len(state_index),)")
        put("output_index", _indices(self.output_index, p, "output_index"))
        b = self.output_index.size
        put("sample", QPSample(
            np.zeros(n), np.zeros((N, n, n)), np.zeros((N, n, m)), np.zeros((N, n)),
            np.zeros((N, p, n)), np.zeros((N, p)), np.zeros((N, p)), np.zeros((N, p, p)),
            np.zeros((N, m, m)), np.zeros((N, m)), np.full((N, b), -np.inf),
            np.full((N, b), np.inf),
        ))
        nv = self.control_horizon * m
        n_rows = nv + N * (self.state_index.size + b)
        put("x_free", np.zeros((N + 1, n)))
        put("gamma", np.zeros((N + 1, n, N * m)))
        put("hessian", np.zeros((nv, nv)))
        put("gradient", np.zeros(nv))
        put("constraints", np.zeros((n_rows, nv)))
        put("lower", np.zeros(n_rows))
        put("upper", np.zeros(n_rows))
        put("row_present", np.zeros(n_rows))
        put("_constant", np.zeros(1))
        put("_quadratic", np.zeros(1))
        dimensions = (n, m, p, N, self.control_horizon)
        put("_qp_arguments", (
            *dimensions, _ptr(self.u_min), _ptr(self.u_max),
            self.state_index.size, _index_ptr(self.state_index), _optional_ptr(self.x_min),
            _optional_ptr(self.x_max), b, _index_ptr(self.output_index),
            *(_optional_ptr(array) for array in self.sample),
            *(_ptr(array) for array in (
                self.x_free, self.gamma, self.hessian, self.gradient, self.constraints,
                self.lower, self.upper, self._constant, self.row_present,
            )),
        ))
        put("_solution_arguments", (
            *dimensions, *(_ptr(array) for array in (
                self.x_free, self.gamma, self.hessian, self.gradient, self._quadratic,
                self.sample.C, self.sample.d,
            )),
        ))

    def load(
        self,
        x0: ArrayLike,
        A: ArrayLike,
        B: ArrayLike,
        c: ArrayLike,
        C: ArrayLike,
        d: ArrayLike,
        r: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        u_ref: ArrayLike,
        y_min: ArrayLike,
        y_max: ArrayLike,
    ) -> None:
        """Copy a sample's data into :attr:`sample` (the fields' shapes; per-stage data may
        also be given once, broadcast to every stage). Raises ValueError naming the first
        argument that does not fit."""
        values = (x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max)
        # Assignment broadcasts and converts like np.asarray(value, dtype=float), without
        # np.copyto's dispatch (a sample's cost is in such calls).
        for name, buffer, value in zip(QPSample._fields, self.sample, values, strict=True):
            try:
                buffer[...] = value
            except (TypeError, ValueError):
                raise ValueError(
                    f"{name} must have shape {buffer.shape} (or one stage's), got "
                    f"{np.shape(value)}"
                ) from None

    @property
    def n_var(self) -> int:
        """nv = Nu m, the QP's variables."""
        return self.hessian.shape[0]

    @property
    def n_rows(self) -> int:
        """Constraint rows."""
        return self.constraints.shape[0]


# -- argument handling -----------------------------------------------------------------------


def _array(value: ArrayLike, name: str) -> NDArray[np.float64]:
    """A C-contiguous, writable float64 array (ctypes' from_buffer needs a writable buffer;
    the kernels only read their inputs)."""
    try:
        array = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers: {exc}") from None
    if not array.flags.writeable:
        array = array.copy()
    return array


def _check(array: NDArray, name: str, shape: tuple[int, ...], text: str) -> None:
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {text}, got {array.shape}")


def _states_and_torques(
    x: ArrayLike, u: ArrayLike, x_name: str, u_name: str, count_name: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """A batch of states (6, count) and its torques (count,), checked; and the count."""
    states = _array(x, x_name)
    if states.ndim != 2 or states.shape[0] != 6:
        raise ValueError(f"{x_name} must have shape (6, {count_name}), got {states.shape}")
    count = states.shape[1]
    torques = _array(u, u_name)
    _check(torques, u_name, (count,), f"({count_name},) = ({count},) to match {x_name}")
    return states, torques, count


def _start_and_torques(
    start: ArrayLike, torques: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """A rollout's start state (6,) and its torques (n,), checked; and n."""
    x0 = _array(start, "start")
    _check(x0, "start", (6,), "(6,)")
    u = _array(torques, "torques")
    if u.ndim != 1:
        raise ValueError(f"torques must have shape (n,), got {u.shape}")
    return x0, u, u.size


#: The argument for a ``double *`` parameter: a ctypes double at the array's first element
#: (``POINTER(c_double)`` argtypes pass it by reference). About 3x cheaper than
#: ``array.ctypes.data_as(...)`` (measured ~0.6 us against ~2.5 us per array here, where a
#: call has up to 15 arrays), and ``from_buffer`` itself refuses a non-contiguous array.
_ptr = ctypes.c_double.from_buffer


@lru_cache(maxsize=64)
def _physical_array(physical: tuple[float, ...]) -> ctypes.Array:
    if len(physical) != 8:
        raise ValueError(f"params.physical must have 8 values, got {len(physical)}")
    return (ctypes.c_double * 8)(*(float(v) for v in physical))


def _physical(params: RobotParameters) -> ctypes.Array:
    """``params.physical`` (m1, m2, m3, l, g, fv1, fv2, fv3) as a C double[8] (cached: the
    conversion would cost more than a small kernel call)."""
    try:
        physical = params.physical
    except AttributeError:
        raise TypeError(
            f"params must be a RobotParameters, got {type(params).__name__}"
        ) from None
    return _physical_array(tuple(physical))


def _indices(values: ArrayLike, size: int, name: str) -> NDArray[np.intc]:
    """Indices into ``size`` components as a C int array (checked: the kernel reads there)."""
    indices = np.asarray(values)
    if indices.ndim != 1 or (indices.size and indices.dtype.kind not in "iu"):
        raise ValueError(f"{name} must be a 1-D array of integers, got {indices!r}")
    if indices.size and (indices.min() < 0 or indices.max() >= size):
        raise ValueError(f"{name} must index the {size} components, got {indices.tolist()}")
    return np.array(indices, dtype=np.intc)  # a copy, C-contiguous


def _parameter_index(values: ArrayLike) -> ctypes.Array:
    """Seven indices into ``RobotParameters.physical`` as a C int[7] (checked; cached, as
    :func:`_physical`: the checks would cost more than the joint estimator's kernel)."""
    try:
        return _parameter_index_array(tuple(np.asarray(values).tolist()))
    except TypeError:  # not a flat sequence (a scalar, nested lists): unhashable or no tuple
        raise ValueError(
            f"physical_index must have shape (7,), got {np.shape(values)}"
        ) from None


@lru_cache(maxsize=16)
def _parameter_index_array(values: tuple) -> ctypes.Array:
    indices = _indices(np.array(values), 8, "physical_index")
    if indices.shape != (7,):
        raise ValueError(f"physical_index must have shape (7,), got {indices.shape}")
    return (ctypes.c_int * 7)(*indices.tolist())


def _optional_ptr(array: NDArray) -> ctypes.c_double | None:
    """``_ptr(array)``, or NULL for an empty array (from_buffer refuses an empty buffer)."""
    return _ptr(array) if array.size else None


def _index_ptr(indices: NDArray[np.intc]) -> ctypes.c_int | None:
    """The argument for an ``int *`` parameter (as :data:`_ptr`), NULL if there are none."""
    return ctypes.c_int.from_buffer(indices) if indices.size else None


# -- the kernels ---------------------------------------------------------------------------


def prediction_model(
    x_bar: ArrayLike, u_bar: ArrayLike, params: RobotParameters, T: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Second-order discretised linearisation along a trajectory (tuned controller).

    Per stage k, with ``f, f_x, f_u = model.linearize(x_bar_k, u_bar_k, params)``::

        a_k = I + T f_x + T^2/2 f_x f_x
        b_k = T f_u + T^2/2 f_x f_u
        c_k = (x_bar_k + T f + T^2/2 f_x f) - a_k x_bar_k - b_k u_bar_k

    so that ``x_{k+1} ~ a_k x_k + b_k u_k + c_k`` (what ``TunedController.compute`` builds).

    Parameters
    ----------
    x_bar : array_like, shape (6, N)
        Linearisation points, one column per stage: theta1..3 (rad), omega1..3 (rad/s).
    u_bar : array_like, shape (N,)
        Torques at joint 2 at the points, N m (not saturated, like ``model.linearize``).
    params : RobotParameters
        Model parameters (masses, length, gravity, friction).
    T : float
        Sample time, s.

    Returns
    -------
    a : ndarray, shape (N, 6, 6)
        State matrices (dimensionless in rad, rad/s units: rows/columns mix 1 and s).
    b : ndarray, shape (N, 6, 1)
        Input matrices, rad/(N m) and rad/(N m s).
    c : ndarray, shape (N, 6)
        Affine terms, rad and rad/s.

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable (see :func:`available`).
    """
    x, u, count = _states_and_torques(x_bar, u_bar, "x_bar", "u_bar", "N")
    physical = _physical(params)
    lib = _load()
    a = np.empty((count, 6, 6))
    b = np.empty((count, 6, 1))
    c = np.empty((count, 6))
    if count:
        lib.bc_prediction_model(
            physical, count, _ptr(x), _ptr(u), float(T), _ptr(a), _ptr(b), _ptr(c)
        )
    return a, b, c


def rk4_step_with_jacobians(
    x: ArrayLike, u: ArrayLike, h: float, params: RobotParameters
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One classical RK4 step of a batch of states, torque held, and its exact Jacobians.

    The same as :func:`brachiation_cosim.controllers.discrete_model.rk4_step_with_jacobians`
    (the Jacobians by the chain rule through the four stages, with the analytic ones of
    ``model.linearize``).

    Parameters
    ----------
    x : array_like, shape (6, n)
        States, one per column: theta1..3 (rad), omega1..3 (rad/s).
    u : array_like, shape (n,)
        Torques at joint 2, N m (not saturated).
    h : float
        Step, s.
    params : RobotParameters
        Model parameters.

    Returns
    -------
    x_next : ndarray, shape (6, n)
        States after the step.
    a : ndarray, shape (n, 6, 6)
        d x_next / d x.
    b : ndarray, shape (n, 6, 1)
        d x_next / d u, rad/(N m) and rad/(N m s).

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    states, torques, count = _states_and_torques(x, u, "x", "u", "n")
    physical = _physical(params)
    lib = _load()
    x_next = np.empty((6, count))
    a = np.empty((count, 6, 6))
    b = np.empty((count, 6, 1))
    if count:
        lib.bc_rk4_step_with_jacobians(
            physical, count, _ptr(states), _ptr(torques), float(h),
            _ptr(x_next), _ptr(a), _ptr(b),
        )
    return x_next, a, b


def rk4_step_per_parameters(
    x: ArrayLike, u: float, h: float, physical: ArrayLike
) -> NDArray[np.float64]:
    """One RK4 step of one state, torque held, under each of several parameter sets.

    The same as :func:`brachiation_cosim.controllers.discrete_model.rk4_step_per_parameters`.

    Parameters
    ----------
    x : array_like, shape (6,)
        The state: theta1..3 (rad), omega1..3 (rad/s).
    u : float
        Torque at joint 2, N m (not saturated).
    h : float
        Step, s.
    physical : array_like, shape (k, 8)
        One parameter set per row, in the order of ``RobotParameters.physical``: m1, m2, m3
        (kg), l (m), g (m/s^2), fv1, fv2, fv3 (N m s/rad).

    Returns
    -------
    x_next : ndarray, shape (6, k)
        The state after the step under each set.

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    state = _array(x, "x")
    _check(state, "x", (6,), "(6,)")
    sets = _array(physical, "physical")
    if sets.ndim != 2 or sets.shape[1] != 8:
        raise ValueError(f"physical must have shape (k, 8), got {sets.shape}")
    lib = _load()
    count = sets.shape[0]
    x_next = np.empty((6, count))
    if count:
        lib.bc_rk4_step_per_parameters(
            count, _ptr(sets), _ptr(state), float(u), float(h), _ptr(x_next)
        )
    return x_next


def rollout_with_feedback(
    start: ArrayLike,
    nominal: ArrayLike,
    torques: ArrayLike,
    gains: ArrayLike,
    h: float,
    limit: float,
    params: RobotParameters,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """RK4 rollout under a feedback-corrected, saturated torque (the swing planner's rollout).

    From ``x_0 = start``, for k = 0..n-1::

        u_k     = clip(torques_k + gains_k (x_k - nominal_k), -limit, limit)
        x_{k+1} = rk4_step(x_k, u_k, h)     (u_k held over the step)

    :func:`brachiation_cosim.controllers.discrete_model.rollout_with_feedback`, the rollouts
    of :func:`brachiation_cosim.controllers.swing_planner.plan_swing`. With zero gains and
    ``limit = inf`` it is an open-loop rollout (nothing is clipped).
    A NaN torque is kept, as Python's ``min(max(u, -limit), limit)`` keeps it.

    Parameters
    ----------
    start : array_like, shape (6,)
        Initial state: theta1..3 (rad), omega1..3 (rad/s).
    nominal : array_like, shape (6, n + 1)
        States the feedback acts around (columns 0..n-1 are used).
    torques : array_like, shape (n,)
        Feedforward torques, N m.
    gains : array_like, shape (n, 1, 6)
        Feedback gains, N m/rad and N m s/rad.
    h : float
        Step (sample time), s.
    limit : float
        Torque bound, N m (>= 0; ``inf`` for none).
    params : RobotParameters
        Model parameters.

    Returns
    -------
    states : ndarray, shape (6, n + 1)
        x_0..x_n.
    applied : ndarray, shape (n,)
        The torques applied, N m.

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    x0, feedforward, count = _start_and_torques(start, torques)
    around = _array(nominal, "nominal")
    _check(around, "nominal", (6, count + 1), f"(6, n + 1) = (6, {count + 1}) to match torques")
    k = _array(gains, "gains")
    _check(k, "gains", (count, 1, 6), f"(n, 1, 6) = ({count}, 1, 6) to match torques")
    physical = _physical(params)
    lib = _load()
    states = np.empty((6, count + 1))
    applied = np.empty(count)
    if count:
        lib.bc_rollout_with_feedback(
            physical, count, _ptr(x0), _ptr(around), _ptr(feedforward), _ptr(k),
            float(h), float(limit), _ptr(states), _ptr(applied),
        )
    else:
        states[:, 0] = x0
    return states, applied


def condensed_qp(
    x0: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    c: ArrayLike,
    C: ArrayLike,
    d: ArrayLike,
    r: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    u_ref: ArrayLike,
    y_min: ArrayLike,
    y_max: ArrayLike,
    qp: CondensedQP,
) -> tuple[float, int]:
    """The condensed QP of the LTV-MPC for one sample, written into ``qp``'s buffers.

    The kernel of :func:`brachiation_cosim.controllers.lmpc_core.condensed_qp`, whose
    docstring states the problem; the same arguments. Units are the caller's.

    Parameters
    ----------
    x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max : array_like
        The sample's data, the fields of :class:`QPSample` (per-stage data stacked or given
        once), copied into ``qp.sample`` (:meth:`CondensedQP.load`).
    qp : CondensedQP
        The QP's structure and buffers.

    Returns
    -------
    constant : float
        The cost's constant term.
    relaxed : int
        Bound rows lifted because no input inside the box can satisfy them.

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable or out of memory.

    Notes
    -----
    The output cost is condensed by the backward recursion of its cost-to-go in state space
    (``mpc.c``), not by forming the output gains as the numpy code does: O(N^2 m n) work
    instead of O(N^3 m^2 p), the same QP to rounding.
    """
    qp.load(x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max)
    relaxed = _load().bc_condensed_qp(*qp._qp_arguments)
    if relaxed < 0:
        raise MemoryError("native condensed_qp: could not allocate its scratch")
    return float(qp._constant[0]), int(relaxed)


def condensed_solution(
    v: ArrayLike, qp: CondensedQP
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """A solution of the condensed QP in the MPC's terms (kernel of
    :func:`brachiation_cosim.controllers.lmpc_core.condensed_solution`).

    Parameters
    ----------
    v : array_like, shape (Nu m,)
        The QP's variables V.
    qp : CondensedQP
        The QP as :func:`condensed_qp` last wrote it (its sample's output map is used).

    Returns
    -------
    u : ndarray, shape (N, m)
        Inputs u_0..u_{N-1} (``u_k = v_min(k, Nu-1)``).
    x : ndarray, shape (N + 1, n)
        Predicted states ``x_free + gamma u``.
    y : ndarray, shape (N, p)
        Predicted outputs ``C_k x_k + d_k``, k = 1..N.
    quadratic : float
        ``0.5 v' hessian v + gradient' v`` (the cost without its constant).

    Raises
    ------
    ValueError
        If v's shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    variables = _array(v, "v")
    if variables.shape != (qp.n_var,):
        raise ValueError(f"v must have shape (nv,) = ({qp.n_var},), got {variables.shape}")
    N = qp.horizon
    u = np.empty((N, qp.n_input))
    x = np.empty((N + 1, qp.n_state))
    y = np.empty((N, qp.n_output))
    _load().bc_condensed_solution(
        *qp._solution_arguments, _ptr(variables), _ptr(u), _ptr(x), _ptr(y)
    )
    return u, x, y, float(qp._quadratic[0])


def gripper_output_map(
    points: ArrayLike, params: RobotParameters
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The free gripper's position and velocity linearised at states (tuned controller).

    Per point ``x_bar = (theta, omega)``, with ``J = d(gripper position)/d(theta)``::

        rows    = [[J, 0], [d(J omega)/d(theta), J]]          (4 x 6)
        offsets = (position(theta), J omega) - rows x_bar

    so that (position, velocity)(x) ~ rows x + offsets near x_bar: the kernel of
    :func:`brachiation_cosim.controllers.discrete_model.gripper_output_map`.

    Parameters
    ----------
    points : array_like, shape (6, N)
        States, one per column: theta1..3 (rad), omega1..3 (rad/s).
    params : RobotParameters
        Model parameters (the length l matters).

    Returns
    -------
    rows : ndarray, shape (N, 4, 6)
        m/rad, m/(rad s) and m/rad (rows of x, y, vx, vy over theta, omega).
    offsets : ndarray, shape (N, 4)
        m and m/s.

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    x = _array(points, "points")
    if x.ndim != 2 or x.shape[0] != 6:
        raise ValueError(f"points must have shape (6, N), got {x.shape}")
    count = x.shape[1]
    physical = _physical(params)
    lib = _load()
    rows = np.empty((count, 4, 6))
    offsets = np.empty((count, 4))
    if count:
        lib.bc_gripper_output_map(physical, count, _ptr(x), _ptr(rows), _ptr(offsets))
    return rows, offsets


def _single_input_model(
    a_mat: ArrayLike, b_mat: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """A batch of (count, 6, 6) state and (count, 6, 1) input matrices, checked."""
    a = _array(a_mat, "a_mat")
    if a.ndim != 3 or a.shape[1:] != (6, 6):
        raise ValueError(f"a_mat must have shape (n, 6, 6), got {a.shape}")
    count = a.shape[0]
    b = _array(b_mat, "b_mat")
    _check(b, "b_mat", (count, 6, 1), f"(n, 6, 1) = ({count}, 6, 1) to match a_mat")
    return a, b, count


def lqr_recursion(
    a_mat: ArrayLike, b_mat: ArrayLike, q: ArrayLike, r: float, p_end: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Backward Riccati recursion of a single-input time-varying LQR.

    From ``P_n = p_end``, for k = n-1..0: ``K_k = -(r + b_k' P b_k)^-1 b_k' P a_k``,
    ``P_k = q + K_k' r K_k + (a_k + b_k K_k)' P_{k+1} (a_k + b_k K_k)``, symmetrised.

    Parameters
    ----------
    a_mat, b_mat : array_like, shapes (n, 6, 6), (n, 6, 1)
        Discrete model x_{k+1} = a_k x_k + b_k u_k (rad, rad/s; N m).
    q : array_like, shape (6, 6)
        State weight per sample (symmetric positive semi-definite).
    r : float
        Input weight per sample, 1/(N m)^2 (> 0).
    p_end : array_like, shape (6, 6)
        Terminal cost-to-go.

    Returns
    -------
    gains : ndarray, shape (n, 1, 6)
        ``u_k = K_k x_k``, N m/rad and N m s/rad.
    costs : ndarray, shape (n + 1, 6, 6)
        Cost-to-go matrices P_0..P_n.
    """
    a, b, count = _single_input_model(a_mat, b_mat)
    q_arr = _array(q, "q")
    _check(q_arr, "q", (6, 6), "(6, 6)")
    p_arr = _array(p_end, "p_end")
    _check(p_arr, "p_end", (6, 6), "(6, 6)")
    lib = _load()
    gains = np.empty((count, 1, 6))
    costs = np.empty((count + 1, 6, 6))
    if not count:
        costs[0] = p_arr
        return gains, costs
    lib.bc_lqr_recursion(
        count, _ptr(a), _ptr(b), _ptr(q_arr), float(r), _ptr(p_arr), _ptr(gains), _ptr(costs)
    )
    return gains, costs


def closed_loop_sensitivities(
    a_mat: ArrayLike, b_mat: ArrayLike, gains: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sensitivities of a rollout under ``u_k = U_k + dv_k + K_k (x_k - xbar_k)`` to dv.

    From ``S_0 = 0``: ``du_k = K_k S_k + e_k`` and ``S_{k+1} = a_k S_k + b_k du_k``, so that
    ``dx_k = S_k dv`` and ``du_k = du[k] @ dv`` to first order.

    Parameters
    ----------
    a_mat, b_mat : array_like, shapes (n, 6, 6), (n, 6, 1)
        Jacobians of the RK4 steps along the rollout.
    gains : array_like, shape (n, 1, 6)
        Feedback gains K_k, N m/rad and N m s/rad.

    Returns
    -------
    sens : ndarray, shape (n + 1, 6, n)
        S_0..S_n (rad and rad/s per N m).
    du : ndarray, shape (n, n)
        Applied torque per unit of dv (dimensionless).
    """
    a, b, count = _single_input_model(a_mat, b_mat)
    k = _array(gains, "gains")
    _check(k, "gains", (count, 1, 6), f"(n, 1, 6) = ({count}, 1, 6) to match a_mat")
    lib = _load()
    sens = np.empty((count + 1, 6, count))
    du = np.empty((count, count))
    if count:
        lib.bc_closed_loop_sensitivities(count, _ptr(a), _ptr(b), _ptr(k), _ptr(sens), _ptr(du))
    else:
        sens[:] = 0.0
    return sens, du


def rollout_with_jacobians(
    start: ArrayLike, torques: ArrayLike, h: float, params: RobotParameters
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """RK4 rollout under held torques and the Jacobians of its steps, in one pass.

    The same as :func:`rollout_with_feedback` without feedback or bound followed by
    :func:`rk4_step_with_jacobians` along it (the states bit for bit: the Jacobians' RK4
    stages are the rollout's), the kernel of
    :func:`brachiation_cosim.controllers.grasp_window_problem.rollout_with_jacobians`.

    Parameters
    ----------
    start : array_like, shape (6,)
        Initial state: theta1..3 (rad), omega1..3 (rad/s).
    torques : array_like, shape (n,)
        Torques at joint 2, N m, each held over its step.
    h : float
        Step, s.
    params : RobotParameters
        Model parameters.

    Returns
    -------
    states : ndarray, shape (6, n + 1)
        x_0..x_n.
    a : ndarray, shape (n, 6, 6)
        d x_{k+1} / d x_k.
    b : ndarray, shape (n, 6, 1)
        d x_{k+1} / d u_k, rad/(N m) and rad/(N m s).

    Raises
    ------
    ValueError
        If a shape is wrong.
    NativeError
        If the kernels are unavailable.
    """
    x0, u, count = _start_and_torques(start, torques)
    physical = _physical(params)
    lib = _load()
    states = np.empty((6, count + 1))
    a = np.empty((count, 6, 6))
    b = np.empty((count, 6, 1))
    if count:
        lib.bc_rollout_with_jacobians(
            physical, count, _ptr(x0), _ptr(u), float(h), _ptr(states), _ptr(a), _ptr(b)
        )
    else:
        states[:, 0] = x0
    return states, a, b


#: The grasp pull's arguments when there is none (not read by the kernel).
_NO_GRASP = np.zeros(6)


class SwingStepQP(NamedTuple):
    """The box QP of one Gauss-Newton step of the grasp-window swing problem
    (:func:`swing_step_qp`): ``minimise 0.5 v' hessian v + gradient' v`` over the moves v,
    ``lower <= v <= upper``; and the problem's cost at the point it was built at."""

    hessian: NDArray[np.float64]
    """(m, m), 1/(N m)^2."""
    gradient: NDArray[np.float64]
    """(m,), 1/(N m)."""
    lower: NDArray[np.float64]
    """(m,), N m."""
    upper: NDArray[np.float64]
    """(m,), N m."""
    cost: float
    """The swing's cost at the rollout the QP linearises (the damping not included)."""


def swing_step_qp(
    states: ArrayLike,
    a_mat: ArrayLike,
    b_mat: ArrayLike,
    torques: ArrayLike,
    params: RobotParameters,
    torque_weights: ArrayLike,
    damping: float,
    first: int,
    references: ArrayLike,
    weights: ArrayLike,
    guard_start: int,
    guard_height: float,
    weight_height: float,
    joint_bound: float,
    starts: ArrayLike | None,
    trust_region: float,
    tau_max: float,
    clearance_end: int = 0,
    clearance_height: float = 0.0,
    grasp_stage: int | None = None,
    grasp_target: ArrayLike | None = None,
    grasp_weights: ArrayLike | None = None,
) -> SwingStepQP:
    """The box QP of one Gauss-Newton step of the grasp-window controller's swing problem.

    The kernel of :func:`brachiation_cosim.controllers.grasp_window_problem.swing_step_qp`, whose
    docstring states the problem; the same arguments. The sensitivities along the rollout are
    computed inside (as :func:`closed_loop_sensitivities` without feedback, but over the
    moves of the blocking: see ``mpc.c``).

    Parameters
    ----------
    states : array_like, shape (6, n + 1)
        The rollout x_0..x_n: theta1..3 (rad), omega1..3 (rad/s).
    a_mat, b_mat : array_like, shapes (n, 6, 6), (n, 6, 1)
        The Jacobians of its steps (:func:`rollout_with_jacobians`).
    torques : array_like, shape (n,)
        The torques it was rolled out under, N m.
    params : RobotParameters
        Model parameters (the length l matters).
    torque_weights : array_like, shape (n,)
        Weights of u_k^2, 1/(N m)^2.
    damping : float
        Levenberg-Marquardt damping, 1/(N m)^2.
    first : int
        The approach segment's first stage, 1 <= first <= n (it runs to stage n).
    references : array_like, shape (n + 1 - first, 4)
        The gripper's (x, y, vx, vy) references on the segment, m and m/s.
    weights : array_like, shape (4,)
        Their weights, 1/m^2 and (s/m)^2.
    guard_start : int
        The guard's first stage, 1 <= guard_start <= first (it runs to stage first - 1).
    guard_height : float
        The height the guard keeps the gripper below, m (relative to the pivot).
    weight_height : float
        Weight of the guard's and the joint bounds' excesses, 1/m^2 and 1/rad^2.
    joint_bound : float
        The joints' bound, rad (|theta_i| beyond it is penalised).
    starts : array_like of int, shape (m,), or None
        The input blocking: the first torque of each block move (0, strictly increasing,
        below n); None for none.
    trust_region : float
        Largest change of a torque, N m (``inf`` for none).
    tau_max : float
        Torque bound, N m.
    clearance_end : int
        A new attempt's clearance covers stages 1..clearance_end - 1 (none below 2).
    clearance_height : float
        The height it keeps the gripper below, m (relative to the pivot).
    grasp_stage : int or None
        The stage pulled towards ``grasp_target`` (1..n), None for no pull.
    grasp_target, grasp_weights : array_like, shape (6,)
        That state (rad, rad/s) and the weights of its errors (1/rad^2, (s/rad)^2).

    Returns
    -------
    SwingStepQP
        hessian (m, m), gradient, lower and upper (m,) (m = n without blocking), and the
        cost at the rollout.

    Raises
    ------
    ValueError
        If a shape or a stage is wrong.
    NativeError
        If the kernels are unavailable or out of memory.
    """
    u = _array(torques, "torques")
    if u.ndim != 1 or u.size < 1:
        raise ValueError(f"torques must have shape (n,) with n >= 1, got {u.shape}")
    n = u.size
    x = _array(states, "states")
    _check(x, "states", (6, n + 1), f"(6, n + 1) = (6, {n + 1}) to match torques")
    a = _array(a_mat, "a_mat")
    _check(a, "a_mat", (n, 6, 6), f"(n, 6, 6) = ({n}, 6, 6) to match torques")
    b = _array(b_mat, "b_mat")
    _check(b, "b_mat", (n, 6, 1), f"(n, 6, 1) = ({n}, 6, 1) to match torques")
    w = _array(torque_weights, "torque_weights")
    _check(w, "torque_weights", (n,), f"(n,) = ({n},) to match torques")
    first, guard_start = int(first), int(guard_start)
    if not 1 <= first <= n:
        raise ValueError(f"first must lie in 1..n = 1..{n}, got {first}")
    if not 1 <= guard_start <= first:
        raise ValueError(f"guard_start must lie in 1..first = 1..{first}, got {guard_start}")
    refs = _array(references, "references")
    _check(refs, "references", (n + 1 - first, 4), f"(n + 1 - first, 4) = ({n + 1 - first}, 4)")
    wz = _array(weights, "weights")
    _check(wz, "weights", (4,), "(4,)")
    if starts is None:
        m, first_moves = n, None
    else:
        # Converted only: the kernel checks the values (cheaper than numpy's checks).
        first_moves = np.ascontiguousarray(starts, dtype=np.intc)
        if first_moves.ndim != 1 or not first_moves.size:
            raise ValueError(f"starts must have shape (m,) with m >= 1, got {first_moves.shape}")
        if not first_moves.flags.writeable:
            first_moves = first_moves.copy()
        m = first_moves.size
    if grasp_stage is None:
        stage, target, pull = -1, _NO_GRASP, _NO_GRASP
    else:
        stage = int(grasp_stage)
        if not 1 <= stage <= n:
            raise ValueError(f"grasp_stage must lie in 1..n = 1..{n}, got {stage}")
        target = _array(grasp_target, "grasp_target")
        _check(target, "grasp_target", (6,), "(6,)")
        pull = _array(grasp_weights, "grasp_weights")
        _check(pull, "grasp_weights", (6,), "(6,)")
    physical = _physical(params)
    lib = _load()
    hessian = np.empty((m, m))
    gradient = np.empty(m)
    lower = np.empty(m)
    upper = np.empty(m)
    cost = ctypes.c_double(0.0)
    status = lib.bc_swing_step_qp(
        physical, n, _ptr(x), _ptr(a), _ptr(b), _ptr(u), _ptr(w), float(damping), first,
        _ptr(refs), _ptr(wz), guard_start, float(guard_height), float(weight_height),
        float(joint_bound), m, None if first_moves is None else _index_ptr(first_moves),
        float(trust_region), float(tau_max), int(clearance_end), float(clearance_height),
        stage, _ptr(target), _ptr(pull), _ptr(hessian), _ptr(gradient), _ptr(lower),
        _ptr(upper), ctypes.byref(cost),
    )
    if status == -2:
        raise ValueError(
            f"starts must rise strictly from 0 below n = {n}, got {first_moves.tolist()}"
        )
    if status < 0:
        raise MemoryError("native swing_step_qp: could not allocate its scratch")
    return SwingStepQP(hessian, gradient, lower, upper, cost.value)


def _filter_arrays(
    mean: ArrayLike, covariance: ArrayLike, measured: ArrayLike, process: ArrayLike,
    measurement: ArrayLike, lower: ArrayLike, upper: ArrayLike,
) -> tuple[NDArray[np.float64], ...]:
    """The joint estimator's arrays of :func:`joint_update` and :func:`joint_through_grasp`,
    checked: mean (13,), covariance (13, 13), measured (6,), process (13, 13), measurement
    (6, 6), lower and upper (7,)."""
    arrays = []
    for value, name, shape in (
        (mean, "mean", (13,)), (covariance, "covariance", (13, 13)), (measured, "measured", (6,)),
        (process, "process", (13, 13)), (measurement, "measurement", (6, 6)),
        (lower, "lower", (7,)), (upper, "upper", (7,)),
    ):
        array = _array(value, name)
        _check(array, name, shape, str(shape))
        arrays.append(array)
    return tuple(arrays)


def joint_update(
    mean: ArrayLike,
    covariance: ArrayLike,
    measured: ArrayLike,
    torque: float,
    sample_time: float,
    nominal: RobotParameters,
    process: ArrayLike,
    measurement: ArrayLike,
    lower: ArrayLike,
    upper: ArrayLike,
    physical_index: ArrayLike,
    difference_step: float,
    held_torque: float = 0.0,
    held_time: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One prediction and correction of the joint estimator's extended Kalman filter.

    The kernel of ``brachiation_cosim.controllers.estimation._joint_update`` (the arithmetic
    of :meth:`~brachiation_cosim.controllers.estimation.JointEstimator.update`), whose
    docstring states it; the same arguments.

    Parameters
    ----------
    mean : array_like, shape (13,)
        The estimate: theta1..3 (rad), omega1..3 (rad/s), then the seven parameters.
    covariance : array_like, shape (13, 13)
        Its covariance.
    measured : array_like, shape (6,)
        The measured state.
    torque : float
        The torque applied over the sample (after ``held_time``), N m.
    sample_time : float
        s.
    nominal : RobotParameters
        The model whose parameters at ``physical_index`` the estimate (``mean[6:]``)
        replaces.
    process : array_like, shape (13, 13)
        Process noise covariance per sample.
    measurement : array_like, shape (6, 6)
        Measurement noise covariance.
    lower, upper : array_like, shape (7,)
        Bounds of the parameter estimate.
    physical_index : array_like of int, shape (7,)
        Where each estimated parameter sits in ``params.physical``.
    difference_step : float
        Relative step of the forward differences in the parameters.
    held_torque : float
        The torque still on the motor at the start of the sample, N m.
    held_time : float
        How long it stays there before ``torque`` replaces it, s (0: ``torque`` acts over the
        whole sample).

    Returns
    -------
    mean : ndarray, shape (13,)
    covariance : ndarray, shape (13, 13)

    Raises
    ------
    ValueError
        If a shape is wrong.
    numpy.linalg.LinAlgError
        If the innovation covariance is singular (as ``np.linalg.solve``).
    NativeError
        If the kernels are unavailable.
    """
    state, cov, y, q, r, lo, hi = _filter_arrays(
        mean, covariance, measured, process, measurement, lower, upper
    )
    index = _parameter_index(physical_index)
    physical = _physical(nominal)
    lib = _load()
    mean_out = np.empty(13)
    cov_out = np.empty((13, 13))
    status = lib.bc_joint_update(
        physical, index, float(difference_step), _ptr(state), _ptr(cov), _ptr(y),
        float(torque), float(held_torque), float(held_time), float(sample_time), _ptr(q),
        _ptr(r), _ptr(lo), _ptr(hi),
        _ptr(mean_out), _ptr(cov_out),
    )
    if status:
        raise np.linalg.LinAlgError("Singular matrix")
    return mean_out, cov_out


def joint_through_grasp(
    mean: ArrayLike,
    covariance: ArrayLike,
    measured: ArrayLike,
    torque: float,
    sample_time: float,
    nominal: RobotParameters,
    process: ArrayLike,
    measurement: ArrayLike,
    lower: ArrayLike,
    upper: ArrayLike,
    physical_index: ArrayLike,
    impact_index: ArrayLike,
    swapped: ArrayLike,
    difference_step: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The joint estimator's step through a sample with a grasp, prediction and correction.

    The kernel of ``brachiation_cosim.controllers.estimation._joint_through_grasp`` (the
    arithmetic of :meth:`~brachiation_cosim.controllers.estimation.JointEstimator.
    through_grasp`), whose docstring states it; the same arguments.

    Parameters
    ----------
    mean : array_like, shape (13,)
        The estimate before the sample: theta1..3 (rad), omega1..3 (rad/s), the seven
        parameters.
    covariance : array_like, shape (13, 13)
        Its covariance.
    measured : array_like, shape (6,)
        The first measurement in the new support frame.
    torque : float
        The torque over the sample, N m.
    sample_time : float
        s.
    nominal : RobotParameters
        The model whose ``physical`` the estimate's parameters replace at ``physical_index``.
    process : array_like, shape (13, 13)
        Process noise of the sample.
    measurement : array_like, shape (6, 6)
        Measurement noise covariance.
    lower, upper : array_like, shape (7,)
        Bounds of the parameters, in their order after the arms' roles are swapped.
    physical_index : array_like of int, shape (7,)
        Where each parameter sits in ``RobotParameters.physical``.
    impact_index : array_like of int, shape (4,)
        The parameters whose forward differences enter the Jacobian (the impact's masses
        and length), as indices into the seven.
    swapped : array_like of int, shape (7,)
        The parameters' order after the grasp (the arms' roles swapped).
    difference_step : float
        Relative step of the forward differences in the parameters.

    Returns
    -------
    mean : ndarray, shape (13,)
    covariance : ndarray, shape (13, 13)
        The filter in the new support frame, corrected by ``measured``.

    Raises
    ------
    ValueError
        If a shape is wrong.
    numpy.linalg.LinAlgError
        If an impact's system or the innovation covariance is singular.
    NativeError
        If the kernels are unavailable.
    """
    state, cov, y, q, r, lo, hi = _filter_arrays(
        mean, covariance, measured, process, measurement, lower, upper
    )
    impact = _indices(np.asarray(impact_index), 7, "impact_index")
    _check(impact, "impact_index", (4,), "(4,)")
    order = _indices(np.asarray(swapped), 7, "swapped")
    _check(order, "swapped", (7,), "(7,)")
    index = _parameter_index(physical_index)
    mean_out = np.empty(13)
    cov_out = np.empty((13, 13))
    status = _load().bc_joint_through_grasp(
        _physical(nominal), index, _index_ptr(impact), _index_ptr(order),
        float(difference_step), _ptr(state), _ptr(cov), _ptr(y), float(torque),
        float(sample_time), _ptr(q), _ptr(r), _ptr(lo), _ptr(hi), _ptr(mean_out),
        _ptr(cov_out),
    )
    if status:
        raise np.linalg.LinAlgError("Singular matrix")
    return mean_out, cov_out


def through_grasp(
    x: ArrayLike, torque: float, sample_time: float, params: RobotParameters,
    capture_time: float,
) -> NDArray[np.float64]:
    """The state at the end of a sample in which the free gripper was captured.

    The kernel of ``brachiation_cosim.controllers.estimation._through_grasp``, whose
    docstring states it (RK4 to the capture, the impact of
    :func:`brachiation_cosim.model.grasp_transition` with its relabelling, RK4 on); the same
    arguments.

    Parameters
    ----------
    x : array_like, shape (6,)
        The state at the start of the sample: theta1..3 (rad), omega1..3 (rad/s).
    torque : float
        The torque held over the sample, N m.
    sample_time : float
        s.
    params : RobotParameters
        The model before the grasp (m1 and m3 swap roles after it).
    capture_time : float
        When the gripper was captured, s after the start of the sample.

    Returns
    -------
    ndarray, shape (6,)
        The state at the end of the sample in the new support frame.

    Raises
    ------
    ValueError
        If a shape is wrong.
    numpy.linalg.LinAlgError
        If the impact's system is singular (as ``np.linalg.solve``).
    NativeError
        If the kernels are unavailable.
    """
    state = _array(x, "x")
    _check(state, "x", (6,), "(6,)")
    out = np.empty(6)
    status = _load().bc_through_grasp(
        _physical(params), _ptr(state), float(torque), float(sample_time),
        float(capture_time), _ptr(out),
    )
    if status:
        raise np.linalg.LinAlgError("Singular matrix")
    return out


def through_grasp_many(
    x: ArrayLike, torque: float, sample_time: float, physicals: ArrayLike,
    capture_times: ArrayLike,
) -> NDArray[np.float64]:
    """:func:`through_grasp` of several cases in one call, the torque and the sample time
    shared (the joint filter's capture-time search and its Jacobian after a grasp).

    Parameters
    ----------
    x : array_like, shape (k, 6)
        The states at the start of the sample: theta1..3 (rad), omega1..3 (rad/s).
    torque : float
        The torque held over the sample, N m.
    sample_time : float
        s.
    physicals : array_like, shape (k, 8)
        Each case's model before the grasp, as ``RobotParameters.physical``.
    capture_times : array_like, shape (k,)
        When the gripper was captured, s after the start of the sample.

    Returns
    -------
    ndarray, shape (k, 6)
        The states at the end of the sample in the new support frame.

    Raises
    ------
    ValueError
        If a shape is wrong.
    numpy.linalg.LinAlgError
        If an impact's system is singular (as ``np.linalg.solve``).
    NativeError
        If the kernels are unavailable.
    """
    states = _array(x, "x")
    if states.ndim != 2 or states.shape[1] != 6:
        raise ValueError(f"x must have shape (k, 6), got {states.shape}")
    count = states.shape[0]
    models = _array(physicals, "physicals")
    _check(models, "physicals", (count, 8), f"(k, 8) = ({count}, 8) to match x")
    times = _array(capture_times, "capture_times")
    _check(times, "capture_times", (count,), f"(k,) = ({count},) to match x")
    out = np.empty((count, 6))
    if count and _load().bc_through_grasp_many(
        count, _ptr(models), _ptr(states), float(torque), float(sample_time), _ptr(times),
        _ptr(out),
    ):
        raise np.linalg.LinAlgError("Singular matrix")
    return out
