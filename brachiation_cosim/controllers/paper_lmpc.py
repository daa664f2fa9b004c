"""The paper's linearized MPC (sections 2.2-3.2), on the generic QP of :mod:`.lmpc_core`."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import model
from ..generated import robot_equations as eq
from .base import ControllerStats, Measurement
from .lmpc_core import DEFAULT_MAX_ITER, LinearTimeVaryingMPC, LTVMPCSolution

if TYPE_CHECKING:
    from ..config import PaperLMPCSettings, RunConfig

__all__ = ["PaperLMPC"]

#: A solution may exceed the torque bound by the solver's tolerance (eps_abs = 1e-9); such a
#: value is put back on the bound. Anything further out is treated as a failed solve.
TORQUE_BOUND_SLACK_NM = 1e-6


class PaperLMPC:
    """Successive-linearization MPC of the paper (eq. 4-7, 20-23), solved by ProxSuite.

    At every sample k, with the measured state x(k):

    1. Linearize f at ``x_r = x(k)``, ``u_r = u(k-1)`` (the torque applied during the previous
       period; ``u_r = 0`` at the first sample) with the controller's own model
       :func:`brachiation_cosim.model.linearize` (its own :class:`RobotParameters`, independent
       of the plant's).
    2. Discretize by forward differences, eq. 7: ``A = I + T f_x``, ``B = T f_u``, and keep the
       affine term ``c = T f(x_r, u_r)`` because x_r is no equilibrium, so that
       ``x(k+1) ~ x_r + c + A (x - x_r) + B (u - u_r)``. The same (A, B, c) serve every stage
       of the horizon (the paper linearizes once per sample; the model is time-varying from
       sample to sample, not along the horizon).
    3. Minimise eq. 21 over the inputs and apply the first one (eq. 20).

    Choices the paper leaves open, and what this class does
    --------------------------------------------------------
    * **Target.** The gripper target lies on the support line ``target_dx`` ahead of the
      holding gripper, (target_dx, 0) in the support frame; the default ``2 l`` is the mirror
      of the start pose (-pi, 0, 0), whose free gripper lies at (-2 l, 0).
    * **Error vs position.** Q weights the gripper's position *error* to the target,
      ``(X - X*)^T Q (X - X*)``; weighting the position itself (eq. 21 read literally) would
      pull the gripper to the pivot.
    * **Output linearization.** The gripper position at stage j is linearized through the
      kinematics Jacobian at x_r: ``X(k+j) ~ X(theta_r) + J(theta_r) (theta(k+j) - theta_r)``.
    * **Horizons.** N1 = 1, N2 = N, Nu = N by default (``control_horizon`` can lower Nu);
      R weights the absolute torque u (not its change, not u - u_r).
      With forward-Euler prediction, theta(k+1) = theta(k) + T omega(k) does not depend on
      u(k), so with N = 2 only the stage-2 gripper position depends on u(k) and u(k+1) is
      driven to 0 by R alone: the controller sees 20 ms ahead.
    * **Eq. 23 (-pi <= theta_i <= pi)** is imposed on the predicted angles of stages 1..N. The
      measured angles are used unwrapped (the plant integrates continuous angles; the FMU
      wraps only when it relabels at a grasp). When the prediction lies beyond a bound whatever
      the torque (e.g. theta1 measured a hair below -pi at the start), that bound's row is
      lifted for this solve (both its bounds set to +-inf, counted in
      ``relaxed_state_bounds``) instead of making the QP infeasible (see lmpc_core).
    * **Torque bound** (eq. 22): ``|u| <= tau_max`` of the controller's parameters, on every u
      of the horizon.
    * **Failure fallback.** If ProxSuite does not report success, or the solution is not
      finite, or it lies beyond the torque bound by more than ``TORQUE_BOUND_SLACK_NM``, the
      failure is counted (``stats.qp_failures`` and ``stats.fallbacks``) and the controller
      applies the second input of the previous optimal sequence (what the previous plan
      intended for this sample), clipped to +-tau_max; without a previous plan it holds the
      previous torque. The torque returned is never NaN and never outside +-tau_max.
    * **After a grasp** the measurement is in the new support frame, arm 3 holds: the
      controller's model swaps m1 and m3 accordingly (friction stays by joint role), as
      :func:`brachiation_cosim.model.grasp_transition` does.

    Parameters
    ----------
    params : RobotParameters
        The controller's model of the robot (nominal parameters; tau_max is the torque bound).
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
    control_horizon : int, optional
        Nu (default N).
    theta_min, theta_max : float
        Bounds of eq. 23, rad.
    max_iter : int
        ProxSuite's limit of outer iterations (default 100, see lmpc_core; lower it to force
        failures in tests).
    """

    @classmethod
    def from_settings(
        cls, settings: PaperLMPCSettings, model_params: model.RobotParameters, run: RunConfig
    ) -> PaperLMPC:
        """The controller of a run with these ``[paper_lmpc]`` settings."""
        return cls(
            model_params,
            sample_time=settings.sample_time,
            horizon=settings.horizon,
            control_horizon=settings.control_horizon or None,
            Q=settings.Q,
            R=settings.R,
            target_dx=run.target_dx,
            theta_min=settings.theta_min,
            theta_max=settings.theta_max,
            max_iter=settings.max_iter,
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
        control_horizon: int | None = None,
        theta_min: float = -math.pi,
        theta_max: float = math.pi,
        max_iter: int = DEFAULT_MAX_ITER,
    ) -> None:
        self.params = model.RobotParameters() if params is None else params
        if sample_time <= 0:
            raise ValueError(f"sample_time must be positive, got {sample_time}")
        self.sample_time = float(sample_time)
        self.horizon = int(horizon)
        self.Q = np.asarray(Q, dtype=float).reshape(2, 2)
        self.R = float(R)
        self.target_dx = 2.0 * self.params.l if target_dx is None else float(target_dx)
        self.tau_max = float(self.params.tau_max)
        x_min = np.array([theta_min] * 3 + [-np.inf] * 3)
        x_max = np.array([theta_max] * 3 + [np.inf] * 3)
        self.qp = LinearTimeVaryingMPC(
            n_state=6,
            n_input=1,
            n_output=2,
            horizon=self.horizon,
            u_min=-self.tau_max,
            u_max=self.tau_max,
            x_min=x_min,
            x_max=x_max,
            control_horizon=control_horizon,
            max_iter=max_iter,
        )
        # The model in each labelling: arm 1 holding (as at t = 0) or arm 3 holding.
        self._params_by_arm = {
            1: self.params,
            3: self.params.with_values(m1=self.params.m3, m3=self.params.m1),
        }
        self._eye = np.eye(6)
        self._output_map = np.zeros((2, 6))  # [J(theta_r), 0], refilled every sample
        self._r_matrix = np.array([[self.R]])
        self.stats = ControllerStats()
        self.last_solution: LTVMPCSolution | None = None
        self.relaxed_state_bounds = 0
        self._u_previous = 0.0
        self._plan: NDArray | None = None

    @property
    def target(self) -> NDArray:
        """Gripper target in the support frame, m."""
        return np.array([self.target_dx, 0.0])

    def reset(self, measurement: Measurement) -> None:
        """Start a new run: u_r = 0, no warm start, fresh statistics."""
        self.stats = ControllerStats()
        self.relaxed_state_bounds = 0
        self._u_previous = 0.0
        self._plan = None
        self.last_solution = None
        self.qp.reset_warm_start()

    def prediction_model(
        self, x_r: ArrayLike, u_r: float, support_arm: int = 1
    ) -> tuple[NDArray, NDArray, NDArray]:
        """The discrete affine model (A, B, c) of eq. 6-7 at (x_r, u_r), absolute coordinates.

        ``x(k+1) ~ A x(k) + B u(k) + c`` with ``A = I + T f_x``, ``B = T f_u`` and
        ``c = x_r + T f(x_r, u_r) - A x_r - B u_r`` (the affine term in absolute form).
        """
        x_r = np.asarray(x_r, dtype=float)
        f, f_x, f_u = model.linearize(x_r, u_r, self._params_by_arm[support_arm])
        T = self.sample_time
        A = self._eye + T * f_x
        B = T * f_u
        c = x_r + T * f - A @ x_r - B[:, 0] * u_r
        return A, B, c

    def compute(self, measurement: Measurement) -> float:
        """Torque for the next sample period, N m (within +-tau_max, never NaN)."""
        start = time.perf_counter()
        x_r = np.asarray(measurement.state, dtype=float)
        arm = measurement.support_arm if measurement.support_arm in (1, 3) else 1
        params = self._params_by_arm[arm]
        u_r = self._u_previous
        A, B, c = self.prediction_model(x_r, u_r, arm)
        # Gripper position and Jacobian from one call of the generated kinematics (what
        # model.gripper_position / gripper_jacobian return, without evaluating it twice).
        _, pos, _, jac = eq.kinematics(params.physical, x_r[:3])
        C = self._output_map
        C[:, :3] = jac
        d = pos - jac @ x_r[:3]
        solution = self.qp.solve(x_r, A, B, c, C, d, self.target, self.Q, self._r_matrix)
        self.last_solution = solution
        self.relaxed_state_bounds += solution.relaxed_state_bounds
        u = float(solution.u[0, 0]) if solution.solved else math.nan
        if math.isfinite(u) and abs(u) <= self.tau_max + TORQUE_BOUND_SLACK_NM:
            u = min(max(u, -self.tau_max), self.tau_max)
            self._plan = solution.u[:, 0].copy()
        else:
            self.stats.qp_failures += 1
            self.stats.fallbacks += 1
            u = self._fallback()
        self._u_previous = u
        self.stats.solve_times_s.append(time.perf_counter() - start)
        return u

    def _fallback(self) -> float:
        """Previous plan shifted by one sample, clipped; else hold the previous torque."""
        if self._plan is not None and self._plan.size > 1:
            candidate = float(self._plan[1])
            self._plan = np.append(self._plan[1:], self._plan[-1])
        else:
            candidate = self._u_previous
        if not math.isfinite(candidate):
            candidate = 0.0
        return min(max(candidate, -self.tau_max), self.tau_max)
