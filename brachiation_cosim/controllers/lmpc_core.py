"""A reusable linear time-varying MPC quadratic program, solved by ProxSuite (dense backend).

The paper's LMPC (:mod:`.paper_lmpc`) and longer-horizon tracking MPCs build on this module.
It knows nothing about the robot: the caller hands it, per sample, the stage matrices of an
affine prediction model, an affine output map with its reference and weights, and gets back
the optimal input sequence and the predicted states.

Problem solved at every call (condensed form: only the inputs are decision variables)::

    minimise   sum_{k=1..N}   (y_k - r_k)^T Q_k (y_k - r_k)
             + sum_{k=0..N-1} (u_k - u_ref_k)^T R_k (u_k - u_ref_k)
    subject to x_0 = x0,
               x_{k+1} = A_k x_k + B_k u_k + c_k        k = 0..N-1
               y_k     = C_k x_k + d_k                  k = 1..N
               u_min <= u_k <= u_max                    k = 0..N-1
               x_min <= x_k <= x_max                    k = 1..N  (finite components only)
               y_min_k <= y_k[j] <= y_max_k             k = 1..N, j in bounded_outputs
               u_k = u_{Nu-1}                           k >= Nu (control horizon)

The coordinates are the caller's choice (absolute, or deviations from a linearization point):
the module only sees the affine model. A terminal cost is a larger ``Q_N``.

Design choices (numerics)
-------------------------
The measurements behind them are in docs/tuned_controller.md, "Design notes: the LTV MPC core".

* The ProxSuite solver is built once (``dense.QP(n_var, 0, n_in)`` and ``init`` on the first
  call) and then only updated; each solve is warm-started from the previous optimal input
  sequence shifted by one sample (last input repeated), which is what the receding horizon
  predicts for the new sample.
* Conditioning: ProxSuite's preconditioner (its equilibration of H and the rows) is kept
  from one sample to the next, and recomputed only when the set of nonzero rows changes
  (output rows that the caller fills only near the grasp), after the state and output rows
  are scaled to unit norm: a preconditioner equilibrated while rows were zero slows every
  later solve that fills them, and one refreshed on unscaled rows reports feasible problems
  infeasible.
* ProxSuite starts every solve with the proximal parameter ``mu_in = INITIAL_MU_IN = 1e-3``
  of the inequality rows (its default 1e-1) and divides it by 10 per outer iteration: with
  the rows at unit scale, starting stiffer skips outer iterations that only shrink mu.
* Per sample, the whole QP (Hessian and gradient with the R and u_ref terms, symmetrised;
  the bound rows, lifted where unreachable, see below) is written by one call of
  :func:`condensed_qp` into buffers built once (:class:`brachiation_cosim.native.CondensedQP`)
  and handed to ProxSuite as they are; :func:`condensed_solution` maps the solution back.
  Both run as C kernels when available, since at the MPC's sizes numpy's call overhead
  outweighs ProxSuite's solve. The kernel condenses the output cost by the backward
  recursion of its cost-to-go in state space, the numpy code (the reference) by the output
  gains; the two agree to rounding.
* Solver accuracy ``eps_abs = eps_rel = 1e-9`` (on primal and dual residuals; the relative
  part scales with the norms of H v, g and C^T z): the problems are small, so a tight
  tolerance costs only a few iterations and keeps the KKT conditions checkable, and the
  relative part keeps the dual residual reachable when the gradients are large.
* Iteration limit ``max_iter = 100`` outer ProxSuite iterations, far above what a solved
  problem takes, so the limit only bounds the time spent on a problem that fails anyway.
* Cold retry: a failed warm solve is retried once from a fresh init (``cold_retry``, default
  on), and only a failed retry is reported as a failure, since a warm-started ProxSuite can
  miss the infeasibility of a jointly infeasible QP that a fresh ``init`` detects quickly.
* A state-bound row that no input inside the box can satisfy (the prediction lies beyond
  the bound whatever the input, e.g. an angle measured a hair below -pi, or an angle whose
  next value is fixed by the current velocity, since Euler's theta(k+1) = theta(k) + T
  omega(k) does not depend on u(k)) would make the QP infeasible. Such a row is lifted for
  this solve (both of its bounds set to +-inf) and counted in ``relaxed_state_bounds``; the
  other rows stay. The bound is not moved to the nearest reachable value instead: two such
  rows often need opposite corners of the input box, which makes the QP infeasible again
  (docs/paper_reproduction.md). Each remaining row is feasible on its own; joint infeasibility of
  several rows remains possible and shows as a failed solve. Output-bound rows (per stage,
  given at each solve) are treated the same way and counted with them.
* The solution is accepted only if ProxSuite reports ``PROXQP_SOLVED`` and every entry is
  finite; anything else (max iterations, primal/dual infeasible, closest-feasible) is reported
  as ``solved = False`` and the caller applies its fallback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import proxsuite
from numpy.typing import ArrayLike, NDArray

from .. import native

__all__ = [
    "DEFAULT_EPS_ABS",
    "DEFAULT_EPS_REL",
    "DEFAULT_MAX_ITER",
    "LTVMPCSolution",
    "LinearTimeVaryingMPC",
    "QPData",
    "condense",
    "condensed_qp",
    "condensed_solution",
    "input_blocking_matrix",
]

#: Default absolute and relative tolerances of ProxSuite (see the module docstring).
DEFAULT_EPS_ABS = 1e-9
DEFAULT_EPS_REL = 1e-9
#: ProxSuite's initial proximal parameter of the inequality rows (its default 1e-1; see the
#: module docstring).
INITIAL_MU_IN = 1e-3
#: Default limit of ProxSuite's outer iterations (see the module docstring).
DEFAULT_MAX_ITER = 100


@dataclass(frozen=True)
class LTVMPCSolution:
    """Result of one :meth:`LinearTimeVaryingMPC.solve`.

    Attributes
    ----------
    u : ndarray, shape (N, m)
        Optimal input sequence u_0..u_{N-1} (caller's units). Only meaningful if ``solved``.
    x : ndarray, shape (N + 1, n)
        Predicted states x_0..x_N under ``u`` (the linear model's prediction).
    y : ndarray, shape (N, p)
        Predicted outputs y_1..y_N.
    solved : bool
        ProxSuite reported success and the solution is finite.
    status : str
        ProxSuite's status name, e.g. ``"PROXQP_SOLVED"``.
    iterations : int
        ProxSuite iterations.
    objective : float
        Cost of the solution (including the constant term), caller's units.
    relaxed_state_bounds : int
        State-bound rows lifted because no admissible input could satisfy them.
    multipliers : ndarray
        ProxSuite's multipliers z of the inequality rows of the solved QP
        (``LinearTimeVaryingMPC.last_problem``; z > 0: upper bound active, z < 0: lower).
    cold_retry : bool
        The warm-started solve failed and the QP was solved again from a fresh init.
    preconditioned : bool
        ProxSuite's preconditioner was computed for this solve: the first one, and any whose
        set of nonzero rows differs from the previous solve's (see the module docstring).
    """

    u: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    solved: bool
    status: str
    iterations: int
    objective: float
    relaxed_state_bounds: int
    multipliers: NDArray[np.float64]
    cold_retry: bool = False
    preconditioned: bool = False


def input_blocking_matrix(horizon: int, control_horizon: int, n_input: int) -> NDArray:
    """Matrix M with U = M V: inputs beyond the control horizon repeat the last free one.

    Parameters
    ----------
    horizon : int
        Prediction horizon N (number of inputs u_0..u_{N-1}).
    control_horizon : int
        Number of free inputs Nu, 1 <= Nu <= N.
    n_input : int
        Inputs per stage m.

    Returns
    -------
    ndarray, shape (N m, Nu m)
    """
    if not 1 <= control_horizon <= horizon:
        raise ValueError(f"control horizon must be in 1..{horizon}, got {control_horizon}")
    blocking = np.zeros((horizon * n_input, control_horizon * n_input))
    eye = np.eye(n_input)
    for k in range(horizon):
        j = min(k, control_horizon - 1)
        blocking[k * n_input : (k + 1) * n_input, j * n_input : (j + 1) * n_input] = eye
    return blocking


@dataclass(frozen=True)
class QPData:
    """The condensed QP of the last solve: minimise 0.5 v'Hv + g'v s.t. l <= C v <= u."""

    H: NDArray[np.float64]
    g: NDArray[np.float64]
    C: NDArray[np.float64]
    l: NDArray[np.float64]  # noqa: E741 - ProxSuite's name
    u: NDArray[np.float64]


def condense(
    x0: NDArray,
    A: NDArray,
    B: NDArray,
    c: NDArray,
    C: NDArray,
    d: NDArray,
    r: NDArray,
    Q: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, float]:
    """The condensed prediction and the output cost of the LTV-MPC, stacked per-stage data.

    With x_{k+1} = A_k x_k + B_k u_k + c_k and y_k = C_k x_k + d_k (shapes (N, n, n),
    (N, n, m), (N, n), (N, p, n), (N, p)), reference r (N, p) and weights Q (N, p, p), for
    U = (u_0..u_{N-1}) stacked: ``x_k = x_free_k + gamma_k U`` and
    ``sum_k (y_k - r_k)' Q_k (y_k - r_k) = U' (H/2) U + g' U + constant``. Returns
    ``x_free`` (N + 1, n), ``gamma`` (N + 1, n, N m), ``y_gain`` (N p, N m), the free output
    error ``y_err_free`` (N p,), ``H`` (N m, N m, not symmetrised), ``g`` (N m,) and the
    constant. The straightforward condensing, kept as the reference of :func:`condensed_qp`
    (whose numpy code builds on it; its C kernel condenses by a cheaper recursion).
    """
    N, n, m = B.shape
    p = C.shape[1]
    x_free = np.empty((N + 1, n))
    gamma = np.zeros((N + 1, n, N * m))
    x_free[0] = x0
    for k in range(N):
        x_free[k + 1] = A[k] @ x_free[k] + c[k]
        gamma[k + 1] = A[k] @ gamma[k]
        gamma[k + 1][:, k * m : (k + 1) * m] += B[k]
    nv = N * m
    y_gain = (C @ gamma[1:]).reshape(N * p, nv)
    y_err_free = ((C @ x_free[1:, :, None])[..., 0] + d - r).reshape(N * p)
    q_y = (Q @ y_gain.reshape(N, p, nv)).reshape(N * p, nv)
    q_err = (Q @ y_err_free.reshape(N, p, 1)).reshape(N * p)
    hessian = 2.0 * (y_gain.T @ q_y)
    gradient = 2.0 * (y_gain.T @ q_err)
    constant = float(y_err_free @ q_err)
    return x_free, gamma, y_gain, y_err_free, hessian, gradient, constant


def _lift_unreachable(
    rows: NDArray, lo: NDArray, hi: NDArray, centre: NDArray, half: NDArray
) -> int:
    """Lift (both bounds to +-inf, in place) the rows ``lo <= rows v <= hi`` that no v inside
    the box centre +- half can satisfy (see the module docstring); return how many."""
    reach_centre = rows @ centre
    spread = np.abs(rows) @ half
    unreachable = (hi < reach_centre - spread) | (lo > reach_centre + spread)
    lo[unreachable] = -np.inf
    hi[unreachable] = np.inf
    return int(unreachable.sum())


def _normalise_rows(rows: NDArray, lo: NDArray, hi: NDArray) -> None:
    """Scale the rows ``lo <= rows v <= hi`` to unit Euclidean norm, in place (zero rows
    stay); see the module docstring."""
    norms = np.linalg.norm(rows, axis=1)
    scale = 1.0 / np.where(norms > 0.0, norms, 1.0)
    rows *= scale[:, None]
    lo *= scale
    hi *= scale


@native.accelerated(native.condensed_qp)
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
    qp: native.CondensedQP,
) -> tuple[float, int]:
    """The condensed QP of :meth:`LinearTimeVaryingMPC.solve` for one sample, into ``qp``.

    The sample's data (see :class:`brachiation_cosim.native.QPSample`: A, B, c, C, d, r, Q
    as for :func:`condense`, R (N, m, m), u_ref (N, m); per-stage data stacked or given
    once) is copied into ``qp.sample`` first. The problem of the module docstring, over
    V = (v_0..v_{Nu-1}), the inputs of the control horizon (``U = M V``,
    :func:`input_blocking_matrix`)::

        minimise 0.5 V' qp.hessian V + qp.gradient' V + constant
        s.t.     qp.lower <= qp.constraints V <= qp.upper

    Rows: V itself (``qp.u_min``/``qp.u_max`` at every stage), the bounded states
    ``qp.state_index`` of stages 1..N (bounds ``qp.x_min``/``qp.x_max``), then the bounded
    outputs ``qp.output_index`` of stages 1..N (bounds ``y_min``/``y_max``, shape (N,
    len(qp.output_index))), each in terms of V; a row no V inside the input box can satisfy
    is lifted; the state and output rows are scaled to unit norm (their bounds with them).
    Also written: ``qp.row_present`` (1 for a nonzero row), ``qp.x_free`` and ``qp.gamma``
    (per unit of U, all N inputs),
    ``x_k = x_free_k + gamma_k U``. Returns the constant and the number of lifted rows.
    Runs as the C kernel :func:`brachiation_cosim.native.condensed_qp` (by another
    algorithm, the same QP to rounding) when available.
    """
    qp.load(x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max)
    x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max = qp.sample
    N, n, m = B.shape
    p = C.shape[1]
    Nu = qp.control_horizon
    blocking = input_blocking_matrix(N, Nu, m)
    x_free, gamma, y_gain, y_err_free, hessian, gradient, constant = condense(
        x0, A, B, c, C, d, r, Q
    )
    r_full = np.zeros((N * m, N * m))
    for k in range(N):
        r_full[k * m : (k + 1) * m, k * m : (k + 1) * m] = R[k]
    u_ref_flat = u_ref.reshape(N * m)
    r_u = r_full @ u_ref_flat
    hessian = blocking.T @ hessian @ blocking + 2.0 * (blocking.T @ r_full @ blocking)
    qp.hessian[:] = 0.5 * (hessian + hessian.T)
    qp.gradient[:] = blocking.T @ gradient - 2.0 * (blocking.T @ r_u)
    constant += float(u_ref_flat @ r_u)
    qp.x_free[:] = x_free
    qp.gamma[:] = gamma

    nv = Nu * m
    centre = np.tile(0.5 * (qp.u_min + qp.u_max), Nu)
    half = np.tile(0.5 * (qp.u_max - qp.u_min), Nu)
    state_rows = (gamma[1:, qp.state_index] @ blocking).reshape(-1, nv)
    state_free = x_free[1:, qp.state_index].reshape(-1)
    lo_x = np.tile(qp.x_min, N) - state_free
    hi_x = np.tile(qp.x_max, N) - state_free
    relaxed = _lift_unreachable(state_rows, lo_x, hi_x, centre, half)
    y_free = (y_err_free + r.reshape(N * p)).reshape(N, p)[:, qp.output_index].reshape(-1)
    output_rows = (y_gain @ blocking).reshape(N, p, nv)[:, qp.output_index].reshape(-1, nv)
    lo_y = y_min.reshape(-1) - y_free
    hi_y = y_max.reshape(-1) - y_free
    relaxed += _lift_unreachable(output_rows, lo_y, hi_y, centre, half)
    _normalise_rows(state_rows, lo_x, hi_x)
    _normalise_rows(output_rows, lo_y, hi_y)
    qp.constraints[:] = np.concatenate([np.eye(nv), state_rows, output_rows])
    qp.row_present[:] = qp.constraints.any(axis=1)
    qp.lower[:] = np.concatenate([np.tile(qp.u_min, Nu), lo_x, lo_y])
    qp.upper[:] = np.concatenate([np.tile(qp.u_max, Nu), hi_x, hi_y])
    return constant, relaxed


@native.accelerated(native.condensed_solution)
def condensed_solution(
    v: NDArray, qp: native.CondensedQP
) -> tuple[NDArray, NDArray, NDArray, float]:
    """A solution V of the QP that :func:`condensed_qp` wrote into ``qp``, in the MPC's terms.

    Returns the inputs u (N, m) (``U = M V``), the predicted states x (N + 1, n) ``=
    x_free + gamma U``, the outputs y (N, p) ``y_k = C_k x_k + d_k`` (the sample's output
    map, stages 1..N) and ``0.5 V' H V + g' V`` (the cost without its constant). Runs as the
    C kernel :func:`brachiation_cosim.native.condensed_solution` when available.
    """
    N, m = qp.horizon, qp.n_input
    u = (input_blocking_matrix(N, qp.control_horizon, m) @ v).reshape(N, m)
    x = qp.x_free + qp.gamma @ u.reshape(N * m)
    y = (qp.sample.C @ x[1:, :, None])[..., 0] + qp.sample.d
    return u, x, y, float(v @ (0.5 * qp.hessian @ v + qp.gradient))


class LinearTimeVaryingMPC:
    """Condensed LTV-MPC QP on a ProxSuite dense solver built once and updated every call.

    Parameters
    ----------
    n_state, n_input, n_output : int
        Dimensions n, m, p of x, u and y.
    horizon : int
        Prediction horizon N >= 1 (stages x_1..x_N are predicted and weighted).
    u_min, u_max : array_like, shape (m,) or scalar
        Input bounds, applied to every u_k (finite).
    x_min, x_max : array_like, shape (n,) or scalar, optional
        State bounds applied to x_1..x_N; infinite components are not constrained.
    control_horizon : int, optional
        Nu (default N): inputs u_Nu..u_{N-1} repeat u_{Nu-1}.
    eps_abs : float
        ProxSuite's absolute tolerance.
    max_iter : int
        ProxSuite's iteration limit (outer iterations).
    eps_rel : float
        ProxSuite's relative tolerance.
    cold_retry : bool
        Retry a failed warm-started solve once from a fresh init (see the module docstring).
    bounded_outputs : sequence of int
        Outputs that may get per-stage bounds at each solve (``y_min``/``y_max`` of
        :meth:`solve`); each adds N constraint rows, infinite bounds leave them inactive.
    max_iter_in : int or None
        ProxSuite's limit on the inner iterations of each outer iteration; None keeps
        ProxSuite's default.

    Notes
    -----
    The API (constructor, :meth:`solve`, :meth:`reset_warm_start`, :class:`LTVMPCSolution`) is
    kept stable for other controllers of the package that reuse it.
    """

    def __init__(
        self,
        n_state: int,
        n_input: int,
        n_output: int,
        horizon: int,
        u_min: ArrayLike,
        u_max: ArrayLike,
        x_min: ArrayLike | None = None,
        x_max: ArrayLike | None = None,
        control_horizon: int | None = None,
        eps_abs: float = DEFAULT_EPS_ABS,
        max_iter: int = DEFAULT_MAX_ITER,
        eps_rel: float = DEFAULT_EPS_REL,
        cold_retry: bool = True,
        bounded_outputs: tuple[int, ...] = (),
        max_iter_in: int | None = None,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.n_state, self.n_input, self.n_output = int(n_state), int(n_input), int(n_output)
        self.horizon = int(horizon)
        self.control_horizon = self.horizon if control_horizon is None else int(control_horizon)
        if not 1 <= self.control_horizon <= self.horizon:
            raise ValueError(
                f"control horizon must be in 1..{self.horizon}, got {self.control_horizon}"
            )
        self.u_min = np.broadcast_to(np.asarray(u_min, dtype=float), (n_input,)).copy()
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (n_input,)).copy()
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))):
            raise ValueError("input bounds must be finite")
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min must not exceed u_max")
        lo = np.full(n_state, -np.inf) if x_min is None else x_min
        hi = np.full(n_state, np.inf) if x_max is None else x_max
        self.x_min = np.broadcast_to(np.asarray(lo, dtype=float), (n_state,)).copy()
        self.x_max = np.broadcast_to(np.asarray(hi, dtype=float), (n_state,)).copy()
        #: state components with at least one finite bound: they get constraint rows
        self._bounded = np.flatnonzero(np.isfinite(self.x_min) | np.isfinite(self.x_max))
        self.n_var = self.control_horizon * n_input
        self.bounded_outputs = np.asarray(bounded_outputs, dtype=int).reshape(-1)
        if np.any((self.bounded_outputs < 0) | (self.bounded_outputs >= self.n_output)):
            raise ValueError(f"bounded_outputs must index the {self.n_output} outputs")
        self._n_state_rows = self.horizon * self._bounded.size
        self.n_in = self.n_var + self._n_state_rows + self.horizon * self.bounded_outputs.size
        self._qp = proxsuite.proxqp.dense.QP(self.n_var, 0, self.n_in)
        self._qp.settings.eps_abs = eps_abs
        self._qp.settings.eps_rel = eps_rel
        self._qp.settings.default_mu_in = INITIAL_MU_IN
        self.cold_retry = bool(cold_retry)
        self._qp.settings.max_iter = int(max_iter)
        if max_iter_in is not None:
            self._qp.settings.max_iter_in = int(max_iter_in)
        self._qp.settings.verbose = False
        self._initialised = False
        self._row_pattern: bytes | None = None
        self._has_problem = False
        self._previous_v: NDArray | None = None
        self._u_lo = np.tile(self.u_min, self.control_horizon)
        self._u_hi = np.tile(self.u_max, self.control_horizon)
        #: warm start: the previous solution shifted by one stage, its last input repeated
        self._shifted_v = np.r_[n_input : self.n_var, self.n_var - n_input : self.n_var]
        # Defaults of the optional arguments of solve: no input reference, no output bounds.
        self._zero_u_ref = np.zeros((self.horizon, n_input))
        self._no_y_min = np.full((self.horizon, self.bounded_outputs.size), -np.inf)
        self._no_y_max = np.full((self.horizon, self.bounded_outputs.size), np.inf)
        # The QP, rewritten in place by every solve and handed to ProxSuite as it is.
        self._problem = native.CondensedQP(
            self.n_state, self.n_input, self.n_output, self.horizon, self.control_horizon,
            self.u_min, self.u_max, self._bounded, self.x_min[self._bounded],
            self.x_max[self._bounded], self.bounded_outputs,
        )

    @property
    def settings(self) -> proxsuite.proxqp.Settings:
        """ProxSuite's settings object (e.g. to change ``max_iter``)."""
        return self._qp.settings

    def reset_warm_start(self) -> None:
        """Forget the previous solution (the next solve starts without a warm start)."""
        self._previous_v = None

    @property
    def last_problem(self) -> QPData | None:
        """The QP of the last solve, 0.5 v'Hv + g'v s.t. l <= C v <= u (copies; None before
        the first solve): for checks and tests."""
        if not self._has_problem:
            return None
        problem = self._problem
        return QPData(
            problem.hessian.copy(), problem.gradient.copy(), problem.constraints.copy(),
            problem.lower.copy(), problem.upper.copy(),
        )

    def solve(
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
        u_ref: ArrayLike | None = None,
        y_min: ArrayLike | None = None,
        y_max: ArrayLike | None = None,
    ) -> LTVMPCSolution:
        """Solve the QP for the current sample.

        Every per-stage argument may be given once (shared by all stages) or stacked with a
        leading stage axis of length N.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Current state.
        A, B, c : array_like, shapes (N,) + (n, n), (n, m), (n,)
            Prediction model x_{k+1} = A_k x_k + B_k u_k + c_k, k = 0..N-1.
        C, d : array_like, shapes (N,) + (p, n), (p,)
            Output map y_k = C_k x_k + d_k at stage k = 1..N (index k-1).
        r : array_like, shape (N,) + (p,)
            Output reference at stages 1..N.
        Q : array_like, shape (N,) + (p, p)
            Output weights (symmetric positive semi-definite).
        R : array_like, shape (m, m) or (N, m, m)
            Input weights for u_0..u_{N-1} (symmetric positive semi-definite; the QP must be
            strictly convex in the free inputs, which R > 0 guarantees).
        u_ref : array_like, shape (N,) + (m,), optional
            Input reference (default zero).
        y_min, y_max : array_like, shape (N, len(bounded_outputs)), optional
            Bounds of the bounded outputs at stages 1..N (default none; +-inf entries leave a
            row inactive).

        Returns
        -------
        LTVMPCSolution
        """
        n, m, p, N = self.n_state, self.n_input, self.n_output, self.horizon
        x0 = np.asarray(x0, dtype=float).reshape(n)
        u_ref = self._zero_u_ref if u_ref is None else u_ref
        if y_min is None or not self.bounded_outputs.size:
            y_min = self._no_y_min
        if y_max is None or not self.bounded_outputs.size:
            y_max = self._no_y_max

        # The sample's data (copied into self._problem.sample, per-stage data given once
        # broadcast to all stages) and the condensed QP (inputs V of the control horizon;
        # x_k = x_free_k + gamma_k U with U = M V all N inputs), its rows and bounds.
        problem = self._problem
        constant, relaxed = condensed_qp(x0, A, B, c, C, d, r, Q, R, u_ref, y_min, y_max, problem)
        self._has_problem = True
        hessian, gradient = problem.hessian, problem.gradient
        c_in, l_in, u_in = problem.constraints, problem.lower, problem.upper
        qp = self._qp
        # Which rows are present (nonzero): the preconditioner is recomputed when that changes
        # (see the module docstring). As bytes: compared in well under a microsecond.
        pattern = problem.row_present.tobytes()
        preconditioned = pattern != self._row_pattern
        if not self._initialised:
            qp.init(hessian, gradient, None, None, c_in, l_in, u_in)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            self._initialised = True
        else:
            qp.update(
                H=hessian, g=gradient, C=c_in, l=l_in, u=u_in,
                update_preconditioner=preconditioned,
            )
        self._row_pattern = pattern
        if self._previous_v is not None:
            start = self._previous_v[self._shifted_v]
        else:
            start = np.clip(np.zeros(self.n_var), self._u_lo, self._u_hi)
        qp.solve(start, None, None)
        info = qp.results.info
        v = np.array(qp.results.x, dtype=float)
        status = info.status.name
        # (a NaN or inf entry makes the sum non-finite; an overflow would only be stricter)
        solved = status == "PROXQP_SOLVED" and math.isfinite(float(v.sum()))
        iterations = int(info.iter)
        cold_retry = False
        if not solved and self.cold_retry:
            # See the module docstring: a warm-started solve of an infeasible or hard problem
            # can stall; a fresh init (new preconditioner, no initial guess) either solves it
            # or detects infeasibility within a few iterations.
            cold_retry = True
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(hessian, gradient, None, None, c_in, l_in, u_in)
            qp.solve()
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            info = qp.results.info
            v = np.array(qp.results.x, dtype=float)
            status = info.status.name
            solved = status == "PROXQP_SOLVED" and math.isfinite(float(v.sum()))
            iterations += int(info.iter)
        if solved:
            u_seq, x_pred, y_pred, quadratic = condensed_solution(v, problem)
            objective = quadratic + constant
        else:
            u_seq = np.full((N, m), np.nan)
            x_pred = np.full((N + 1, n), np.nan)
            y_pred = np.full((N, p), np.nan)
            objective = np.nan
        self._previous_v = v if solved else None
        return LTVMPCSolution(
            u=u_seq,
            x=x_pred,
            y=y_pred,
            solved=solved,
            status=status,
            iterations=iterations,
            objective=objective,
            relaxed_state_bounds=relaxed,
            multipliers=np.array(qp.results.z, dtype=float),
            cold_retry=cold_retry,
            preconditioned=preconditioned or cold_retry,
        )
