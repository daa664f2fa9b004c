"""Nonlinear MPC of the paper's problem: IPOPT, and a real-time iteration on ProxSuite.

The controller solves, at every sample k with the measured state x(k), the nonlinear
counterpart of the paper's linear MPC (:class:`.paper_lmpc.PaperLMPC`): the same horizon N,
the same weights and the same bounds, with the exact model in place of its linearisation::

    minimise   sum_{j=1..N} (p(x_j) - X*)^T Q (p(x_j) - X*)  +  R sum_{j=0..N-1} u_j^2
    subject to x_0 = x(k)
               x_{j+1} = F(x_j, u_j)                      j = 0..N-1  (shooting defects)
               |u_j| <= tau_max                           j = 0..N-1  (eq. 22)
               theta_min <= theta_i,j <= theta_max        j = 1..N, i = 1..3  (eq. 23)

``p`` is the free gripper's position (the exact kinematics), ``X* = (target_dx, 0)`` the
target in the support frame, and ``F`` one classical RK4 step over the sample time T of the
model of :mod:`brachiation_cosim.equations` with the torque held, the CasADi function of
:func:`brachiation_cosim.analysis.energy_reference.casadi_rk4_step` (generated from the SymPy
equations, not written again). As in the paper's LMPC, the stage-N term is the terminal
cost (no extra terminal weight), and the first input is applied.

Two solvers of the same problem
-------------------------------
* ``solver = "ipopt"``: multiple shooting (the nodes x_0..x_N and the inputs are the
  variables, the defects equality constraints), the NLP built once per controller with
  ``casadi.nlpsol`` over SX (exact Hessian) and re-solved each sample with the new x(k) as a
  parameter. IPOPT options: :data:`IPOPT_OPTIONS` (``tol`` and ``max_iter`` from the
  settings; MUMPS, the linear solver shipped in the casadi wheel). Warm start: the previous
  solution shifted by one sample (the last node propagated by F under the last input, which
  is repeated), with its multipliers, and IPOPT's ``warm_start_init_point``.
* ``solver = "rti"``: the real-time iteration, one Gauss-Newton SQP step per sample of the
  same multiple-shooting NLP. The defects are linearised at the nodes of the shifted previous
  solution (``x_0`` replaced by the measurement), ``x_{j+1} ~ F(xb_j, ub_j) + A_j (x_j - xb_j)
  + B_j (u_j - ub_j)``, and the gripper position at the nodes, ``p(x_j) ~ p(xb_j) +
  J_j (x_j - xb_j)``; the Gauss-Newton QP (full step) is condensed onto the inputs and solved
  by :class:`.lmpc_core.LinearTimeVaryingMPC`: ProxSuite built once, updated and warm-started
  each sample, tolerances 1e-9. Its solution (inputs and predicted nodes) is the next
  sample's linearisation point after the shift. Iterated at a fixed x(k), the step converges
  to the NLP's KKT point, IPOPT's solution (a test checks it).

Joint bounds the prediction cannot satisfy
------------------------------------------
As in the LMPC (see :mod:`.lmpc_core`), a joint bound of stage j that no admissible input
sequence can satisfy is lifted for that sample (both bounds to +-inf) and counted in
``relaxed_state_bounds``; otherwise a measured angle beyond +-pi, or a swing that carries it
there whatever the torque, makes the problem infeasible. Reachability is judged on the
linearisation of the shooting at the sample's initial guess (the condensed sensitivities of
the stage angles to the inputs, over the box |u| <= tau_max): the rule of the LMPC applied
to the nonlinear prediction. The RTI's QP applies it itself; the IPOPT variant computes the
same linearisation only when a node of its initial guess lies beyond a joint bound (otherwise
the guess shows every row reachable), and its cost counts in the time per sample.

Failures
--------
A solve that IPOPT does not report as ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``,
a QP that ProxSuite does not solve, a non-finite input or one beyond tau_max by more than
:data:`TORQUE_BOUND_SLACK_NM` is counted (``stats.qp_failures``, ``stats.fallbacks``) and the
controller applies the first input of its initial guess (what the previous plan intended for
this sample), clipped to +-tau_max. The returned torque is never NaN and never outside
+-tau_max. After a grasp (a new support frame) the guess is rebuilt cold: the rollout of F
with u = 0, and the controller's model swaps m1 and m3 as the PaperLMPC does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import model
from ..errors import ConfigError
from .base import ControllerStats, Measurement
from .lmpc_core import DEFAULT_MAX_ITER, LinearTimeVaryingMPC

__all__ = [
    "IPOPT_OPTIONS",
    "MAX_NMPC_HORIZON",
    "SOLVERS",
    "NMPCRTISettings",
    "NMPCSettings",
    "NMPCSolution",
    "NonlinearMPC",
]

#: The solvers of :class:`NonlinearMPC`.
SOLVERS = ("ipopt", "rti")
#: IPOPT options besides ``tol`` and ``max_iter`` (set from the settings).
IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",  # no banner
    "warm_start_init_point": "yes",
    # A warm start is near the solution: push it little into the interior of the bounds.
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "mu_init": 1e-3,
}
#: A solution may exceed the torque bound by the solver's tolerance; it is put back on it.
TORQUE_BOUND_SLACK_NM = 1e-6
#: The longest horizon accepted, samples (the NLP grows linearly; beyond this it is a typo).
MAX_NMPC_HORIZON = 200
_IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class NMPCSolution:
    """One solve of :meth:`NonlinearMPC.solve`.

    Attributes
    ----------
    u : ndarray, shape (N,)
        Optimal inputs u_0..u_{N-1}, N m (NaN when not solved).
    x : ndarray, shape (N + 1, 6)
        The shooting nodes x_0..x_N, rad and rad/s (IPOPT's nodes; for the RTI the QP's
        prediction, the linearised defects closed).
    solved : bool
        The solver reported success and the solution is finite.
    status : str
        IPOPT's return status, or ProxSuite's status of the RTI's QP.
    iterations : int
        IPOPT iterations, or SQP iterations of the RTI (1 per sample).
    qp_iterations : int
        ProxSuite iterations of the RTI's QPs (0 for IPOPT).
    relaxed_state_bounds : int
        Joint-bound rows lifted for this solve (see the module docstring).
    objective : float
        The NLP's cost at the solution (IPOPT), or the Gauss-Newton QP's cost (RTI).
    """

    u: NDArray[np.float64]
    x: NDArray[np.float64]
    solved: bool
    status: str
    iterations: int
    qp_iterations: int
    relaxed_state_bounds: int
    objective: float


class NonlinearMPC:
    """Nonlinear MPC with the paper's cost and bounds (see the module docstring).

    Parameters
    ----------
    params : RobotParameters, optional
        The controller's model (nominal parameters; tau_max is the torque bound).
    sample_time : float
        T, s (paper: 0.01).
    horizon : int
        N (paper: 2).
    Q : array_like, shape (2, 2)
        Weight of the gripper position error, 1/m^2 (paper: diag(5, 150)).
    R : float
        Weight of the torque, 1/(N m)^2 (paper: 1).
    target_dx : float, optional
        Target distance ahead of the pivot along the line, m (default 2 l).
    theta_min, theta_max : float
        Joint bounds of eq. 23, rad.
    solver : {"ipopt", "rti"}
        IPOPT to convergence, or one Gauss-Newton step with ProxSuite per sample.
    max_iter : int
        IPOPT's iteration limit.
    tol : float
        IPOPT's convergence tolerance (its ``tol``).
    qp_max_iter : int
        ProxSuite's limit of outer iterations (RTI).
    """

    @classmethod
    def from_settings(
        cls, settings: NMPCSettings, model_params: model.RobotParameters, run: Any
    ) -> NonlinearMPC:
        """The controller of a run with these ``[nmpc]`` or ``[nmpc_rti]`` settings."""
        return cls(
            model_params,
            sample_time=settings.sample_time,
            horizon=settings.horizon,
            Q=settings.Q,
            R=settings.R,
            target_dx=run.target_dx,
            theta_min=settings.theta_min,
            theta_max=settings.theta_max,
            solver=settings.solver,
            max_iter=settings.max_iter,
            tol=settings.tol,
            qp_max_iter=settings.qp_max_iter,
        )

    def __init__(
        self,
        params: model.RobotParameters | None = None,
        *,
        sample_time: float = 0.01,
        horizon: int = 2,
        Q: ArrayLike = ((5.0, 0.0), (0.0, 150.0)),
        R: float = 1.0,
        target_dx: float | None = None,
        theta_min: float = -math.pi,
        theta_max: float = math.pi,
        solver: str = "ipopt",
        max_iter: int = 100,
        tol: float = 1e-8,
        qp_max_iter: int = DEFAULT_MAX_ITER,
    ) -> None:
        import casadi as ca

        from ..analysis.energy_reference import casadi_gripper, casadi_rk4_step

        if sample_time <= 0:
            raise ValueError(f"sample_time must be positive, got {sample_time}")
        if not 1 <= int(horizon) <= MAX_NMPC_HORIZON:
            raise ValueError(f"horizon must be in 1..{MAX_NMPC_HORIZON}, got {horizon}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        self.params = model.RobotParameters() if params is None else params
        self.sample_time = float(sample_time)
        self.horizon = N = int(horizon)
        self.Q = np.asarray(Q, dtype=float).reshape(2, 2)
        self.R = float(R)
        self.target_dx = 2.0 * self.params.l if target_dx is None else float(target_dx)
        self.tau_max = float(self.params.tau_max)
        self.theta_min, self.theta_max = float(theta_min), float(theta_max)
        self.solver = solver
        self._params_by_arm = {
            1: self.params,
            3: self.params.with_values(m1=self.params.m3, m3=self.params.m1),
        }

        step = casadi_rk4_step(self.sample_time)
        gripper = casadi_gripper()
        x = ca.SX.sym("x", 6)
        u = ca.SX.sym("u")
        p = ca.SX.sym("p", 8)
        x_next = step(x, u, p)
        position = gripper(x, p)[:2]
        # The shooting's linearisation at the N + 1 nodes of a guess, in one call:
        # (X (6, N + 1), U (1, N), p) -> A (6, 6 N), B (6, N), c (6, N), C (2, 6 N), d (2, N),
        # the blocks of stage j side by side (see _linearisation).
        defects = ca.Function(
            "defects", [x, u, p], [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u)]
        ).map(N)
        outputs = ca.Function("output", [x, p], [position, ca.jacobian(position, x)]).map(N)
        X = ca.SX.sym("X", 6, N + 1)
        U = ca.SX.sym("U", 1, N)
        f, fx, fu = defects(X[:, :N], U, p)
        pos, jac = outputs(X[:, 1:], p)
        c_cols, d_cols = [], []
        for j in range(N):
            c_cols.append(
                f[:, j] - ca.mtimes(fx[:, 6 * j : 6 * j + 6], X[:, j]) - fu[:, j] * U[0, j]
            )
            d_cols.append(pos[:, j] - ca.mtimes(jac[:, 6 * j : 6 * j + 6], X[:, j + 1]))
        self._linearise = ca.Function(
            "linearise", [X, U, p], [fx, fu, ca.horzcat(*c_cols), jac, ca.horzcat(*d_cols)]
        )
        self._rollout = step.mapaccum(N)
        self._step = step

        x_min = np.array([self.theta_min] * 3 + [-np.inf] * 3)
        x_max = np.array([self.theta_max] * 3 + [np.inf] * 3)
        self._x_min, self._x_max = x_min, x_max
        if solver == "ipopt":
            self._build_nlp(ca, step, gripper, int(max_iter), float(tol))
            self._qp = None
        else:
            self._qp = LinearTimeVaryingMPC(
                n_state=6, n_input=1, n_output=2, horizon=N,
                u_min=-self.tau_max, u_max=self.tau_max, x_min=x_min, x_max=x_max,
                max_iter=int(qp_max_iter),
            )
        self._r_matrix = np.array([[self.R]])
        self.stats = ControllerStats()
        self.iterations: list[int] = []
        self.qp_iterations: list[int] = []
        self.relaxed_state_bounds = 0
        self.last_solution: NMPCSolution | None = None
        self._x_guess: NDArray | None = None
        self._u_guess: NDArray | None = None
        self._lam_x: NDArray | None = None
        self._lam_g: NDArray | None = None
        self._grasps = 0
        self._phys = np.asarray(self.params.physical, dtype=float)

    # ------------------------------------------------------------------ construction

    def _build_nlp(self, ca: Any, step: Any, gripper: Any, max_iter: int, tol: float) -> None:
        """The multiple-shooting NLP of the module docstring, as an IPOPT solver."""
        N = self.horizon
        X = ca.SX.sym("X", 6, N + 1)
        U = ca.SX.sym("U", 1, N)
        P = ca.SX.sym("P", 6 + 2 + 8)  # x(k), target, physical parameters
        x0, target, phys = P[:6], P[6:8], P[8:]
        Q = ca.DM(self.Q)
        cost = 0
        defects = [X[:, 0] - x0]
        for j in range(N):
            defects.append(X[:, j + 1] - step(X[:, j], U[0, j], phys))
            error = gripper(X[:, j + 1], phys)[:2] - target
            cost += ca.mtimes([error.T, Q, error]) + self.R * U[0, j] ** 2
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        options = {
            "ipopt": {**IPOPT_OPTIONS, "tol": tol, "max_iter": max_iter},
            "print_time": False,
        }
        self._nlp = ca.nlpsol(
            "nmpc", "ipopt", {"x": w, "p": P, "f": cost, "g": ca.vertcat(*defects)}, options
        )
        n_w = 6 * (N + 1) + N
        self._lbx = np.full(n_w, -np.inf)
        self._ubx = np.full(n_w, np.inf)
        self._lbx[6 * (N + 1):] = -self.tau_max
        self._ubx[6 * (N + 1):] = self.tau_max
        self._n_g = 6 * (N + 1)

    # ------------------------------------------------------------------ the protocol

    @property
    def target(self) -> NDArray:
        """Gripper target in the support frame, m."""
        return np.array([self.target_dx, 0.0])

    def reset(self, measurement: Measurement) -> None:
        """Start a new run: cold guess, fresh statistics."""
        self.stats = ControllerStats()
        self.iterations = []
        self.qp_iterations = []
        self.relaxed_state_bounds = 0
        self.last_solution = None
        self._x_guess = self._u_guess = None
        self._lam_x = self._lam_g = None
        self._grasps = measurement.grasp_count
        if self._qp is not None:
            self._qp.reset_warm_start()

    def compute(self, measurement: Measurement) -> float:
        """Torque for the next sample period, N m (within +-tau_max, never NaN)."""
        start = time.perf_counter()
        arm = measurement.support_arm if measurement.support_arm in (1, 3) else 1
        if measurement.grasp_count != self._grasps:
            # A new support frame: the previous plan's nodes mean nothing in it.
            self._grasps = measurement.grasp_count
            self._x_guess = self._u_guess = None
            self._lam_x = self._lam_g = None
            if self._qp is not None:
                self._qp.reset_warm_start()
        fallback = (
            float(self._u_guess[0]) if self._u_guess is not None else 0.0
        )
        solution = self.solve(measurement.state, arm)
        self.iterations.append(solution.iterations)
        self.qp_iterations.append(solution.qp_iterations)
        self.relaxed_state_bounds += solution.relaxed_state_bounds
        u = float(solution.u[0]) if solution.solved else math.nan
        if math.isfinite(u) and abs(u) <= self.tau_max + TORQUE_BOUND_SLACK_NM:
            u = min(max(u, -self.tau_max), self.tau_max)
        else:
            self.stats.qp_failures += 1
            self.stats.fallbacks += 1
            u = min(max(fallback if math.isfinite(fallback) else 0.0, -self.tau_max),
                    self.tau_max)
        self._shift()
        self.stats.solve_times_s.append(time.perf_counter() - start)
        return u

    # ------------------------------------------------------------------ solving

    def solve(self, state: ArrayLike, support_arm: int = 1, iterations: int = 1) -> NMPCSolution:
        """Solve the problem at ``state`` from the current guess; the guess becomes the answer.

        Parameters
        ----------
        state : array_like, shape (6,)
            x(k): theta1..3 (rad), omega1..3 (rad/s) in the support frame.
        support_arm : int
            1 or 3, the arm that holds the line (selects the model's m1/m3).
        iterations : int
            RTI only: Gauss-Newton steps at this state (1 in the loop; more converge to the
            NLP's solution). IPOPT iterates to its tolerance whatever this is.

        Returns
        -------
        NMPCSolution
        """
        x0 = np.asarray(state, dtype=float).reshape(6)
        phys = np.asarray(self._params_by_arm[support_arm].physical, dtype=float)
        if self._x_guess is None or self._u_guess is None:
            self._u_guess = np.zeros(self.horizon)
            self._x_guess = self._rollout_from(x0, self._u_guess, phys)
        self._x_guess[0] = x0
        self._phys = phys
        if self.solver == "ipopt":
            solution = self._solve_ipopt(x0, phys)
        else:
            for _ in range(max(1, int(iterations))):
                solution = self._solve_rti(x0, phys)
                if not solution.solved:
                    break
                self._x_guess, self._u_guess = solution.x.copy(), solution.u.copy()
        self.last_solution = solution
        if solution.solved:
            self._x_guess = solution.x.copy()
            self._u_guess = solution.u.copy()
        return solution

    def _rollout_from(self, x0: NDArray, u: NDArray, phys: NDArray) -> NDArray:
        nodes = self._rollout(x0, u.reshape(1, -1), phys).full().T  # (N, 6)
        return np.vstack([x0, nodes])

    def _linearisation(
        self, phys: NDArray
    ) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """(A, B, c) of the defects and (C, d) of the gripper position at the guess's nodes.

        ``x_{j+1} ~ A_j x_j + B_j u_j + c_j`` (j = 0..N-1) and ``p(x_j) ~ C_j x_j + d_j``
        (j = 1..N, index j - 1), absolute coordinates.
        """
        N = self.horizon
        fx, fu, c, jac, d = self._linearise(self._x_guess.T, self._u_guess.reshape(1, N), phys)
        A = fx.full().reshape(6, N, 6).transpose(1, 0, 2)
        B = fu.full().T.reshape(N, 6, 1)
        C = jac.full().reshape(2, N, 6).transpose(1, 0, 2)
        c, d = c.full().T, d.full().T
        return A, B, c, C, d

    def _unreachable(self, x0: NDArray, A: NDArray, B: NDArray, c: NDArray) -> NDArray:
        """Joint-bound rows (N, 3, [lower, upper]) no admissible input can satisfy, judged
        on the linearised shooting (the LMPC's rule, see the module docstring)."""
        N = self.horizon
        free = x0.copy()
        gain = np.zeros((6, N))
        lifted = np.zeros((N, 3), dtype=bool)
        for j in range(N):
            free = A[j] @ free + c[j]
            gain = A[j] @ gain
            gain[:, j] += B[j, :, 0]
            spread = self.tau_max * np.abs(gain[:3]).sum(axis=1)
            lifted[j] = (free[:3] - spread > self.theta_max) | (free[:3] + spread < self.theta_min)
        return lifted

    def _solve_ipopt(self, x0: NDArray, phys: NDArray) -> NMPCSolution:
        N = self.horizon
        theta = self._x_guess[1:, :3]
        if np.any(theta < self.theta_min) or np.any(theta > self.theta_max):
            A, B, c, _, _ = self._linearisation(phys)
            lifted = self._unreachable(x0, A, B, c)
        else:  # the guess itself satisfies every joint bound: none is unreachable
            lifted = np.zeros((N, 3), dtype=bool)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        theta_lo = np.where(lifted, -np.inf, self.theta_min)
        theta_hi = np.where(lifted, np.inf, self.theta_max)
        nodes_lo = lbx[: 6 * (N + 1)].reshape(N + 1, 6)
        nodes_hi = ubx[: 6 * (N + 1)].reshape(N + 1, 6)
        nodes_lo[1:, :3] = theta_lo
        nodes_hi[1:, :3] = theta_hi
        guess = np.concatenate([self._x_guess.reshape(-1), self._u_guess])
        # An initial point inside the (possibly tighter) bounds.
        guess = np.clip(guess, lbx, ubx)
        arguments: dict[str, Any] = {
            "x0": guess, "p": np.concatenate([x0, self.target, phys]),
            "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0,
        }
        if self._lam_x is not None and self._lam_g is not None:
            arguments["lam_x0"] = self._lam_x
            arguments["lam_g0"] = self._lam_g
        result = self._nlp(**arguments)
        stats = self._nlp.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.array(result["x"]).reshape(-1)
        solved = status in _IPOPT_SUCCESS and bool(np.all(np.isfinite(w)))
        if solved:
            self._lam_x = np.array(result["lam_x"]).reshape(-1)
            self._lam_g = np.array(result["lam_g"]).reshape(-1)
            x_nodes = w[: 6 * (N + 1)].reshape(N + 1, 6)
            u = w[6 * (N + 1):].copy()
        else:
            self._lam_x = self._lam_g = None
            x_nodes = np.full((N + 1, 6), np.nan)
            u = np.full(N, np.nan)
        return NMPCSolution(
            u=u, x=x_nodes, solved=solved, status=status,
            iterations=int(stats.get("iter_count", 0)), qp_iterations=0,
            relaxed_state_bounds=int(lifted.sum()), objective=float(result["f"]),
        )

    def _solve_rti(self, x0: NDArray, phys: NDArray) -> NMPCSolution:
        A, B, c, C, d = self._linearisation(phys)
        qp = self._qp.solve(x0, A, B, c, C, d, self.target, self.Q, self._r_matrix)
        return NMPCSolution(
            u=qp.u[:, 0].copy(), x=qp.x.copy(), solved=qp.solved, status=qp.status,
            iterations=1, qp_iterations=qp.iterations,
            relaxed_state_bounds=qp.relaxed_state_bounds, objective=qp.objective,
        )

    def _shift(self) -> None:
        """The guess for the next sample: the plan shifted by one sample, its last input
        repeated and its last node propagated by F; the multipliers shifted alike."""
        if self._x_guess is None or self._u_guess is None:
            return
        N = self.horizon
        u_next = np.append(self._u_guess[1:], self._u_guess[-1])
        last = self._step(self._x_guess[-1], self._u_guess[-1], self._phys).full().reshape(-1)
        if not np.all(np.isfinite(last)):
            last = self._x_guess[-1]
        self._x_guess = np.vstack([self._x_guess[1:], last])
        self._u_guess = u_next
        if self._lam_x is not None and self._lam_g is not None:
            nodes = self._lam_x[: 6 * (N + 1)].reshape(N + 1, 6)
            inputs = self._lam_x[6 * (N + 1):]
            self._lam_x = np.concatenate(
                [np.vstack([nodes[1:], nodes[-1]]).reshape(-1), np.append(inputs[1:], inputs[-1])]
            )
            g = self._lam_g.reshape(N + 1, 6)
            self._lam_g = np.vstack([g[1:], g[-1]]).reshape(-1)


@dataclass(frozen=True)
class NMPCSettings:
    """Keys of the ``[nmpc]`` table: nonlinear MPC with the paper's cost (defaults: the paper).

    Attributes
    ----------
    horizon : int
        Prediction horizon N (stages 1..N weighted), 1..MAX_NMPC_HORIZON.
    sample_time : float
        T, s, > 0 (also the RK4 step of the prediction).
    Q : 2x2 matrix
        Weight of the gripper position error, 1/m^2, symmetric PSD.
    R : float
        Weight of the torque, 1/(N m)^2, > 0.
    theta_min, theta_max : float
        Joint bounds of eq. 23, rad.
    solver : str
        ``"ipopt"`` (IPOPT to convergence each sample) or ``"rti"`` (one Gauss-Newton step
        per sample, its QP on ProxSuite).
    max_iter : int
        IPOPT's iteration limit per sample, >= 1.
    tol : float
        IPOPT's convergence tolerance, 1e-12..1.
    qp_max_iter : int
        ProxSuite's limit of outer iterations of the RTI's QP, >= 1.
    """

    horizon: int = 2
    sample_time: float = 0.01
    Q: tuple[tuple[float, ...], ...] = ((5.0, 0.0), (0.0, 150.0))
    R: float = 1.0
    theta_min: float = -math.pi
    theta_max: float = math.pi
    solver: str = "ipopt"
    max_iter: int = 100
    tol: float = 1e-8
    qp_max_iter: int = DEFAULT_MAX_ITER

    def validate(self) -> None:
        """Raise ConfigError naming the first bad key."""
        from ..config import check_paper_cost

        if not 1 <= self.horizon <= MAX_NMPC_HORIZON:
            raise ConfigError(f"horizon: must be in 1..{MAX_NMPC_HORIZON}, got {self.horizon}")
        check_paper_cost(self)
        if self.solver not in SOLVERS:
            raise ConfigError(
                f"solver: must be one of {', '.join(SOLVERS)}, got {self.solver!r}"
            )
        if self.max_iter < 1:
            raise ConfigError(f"max_iter: must be >= 1, got {self.max_iter}")
        if not 1e-12 <= self.tol <= 1.0:
            raise ConfigError(f"tol: must be in 1e-12..1, got {self.tol}")
        if self.qp_max_iter < 1:
            raise ConfigError(f"qp_max_iter: must be >= 1, got {self.qp_max_iter}")


@dataclass(frozen=True)
class NMPCRTISettings(NMPCSettings):
    """Keys of the ``[nmpc_rti]`` table: those of :class:`NMPCSettings`, with the real-time
    iteration as the default solver (``solver = "rti"``)."""

    solver: str = "rti"
